"""The experiment configuration: Hydra composes the configs, pydantic validates them (the only place).

The default configs are ``conf/`` at the project's top, shipped in the wheel as the package
``cnmp_cli.conf`` (read as ``pkg://cnmp_cli.conf``); a user's folder (``--config-dir DIR``, or a ``conf/``
in the working folder) is layered over them: its files win where both have one, and its new groups and
options join the package's.
"""

from __future__ import annotations

import importlib.util
import re
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import yaml
from omegaconf import OmegaConf, open_dict
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cnmp_cli.errors import CnmpError
from cnmp_cli.model.cnmp import ModelConfig

CONF_DIR = Path(importlib.util.find_spec("cnmp_cli.conf").submodule_search_locations[0]).resolve()  # defaults
PACKAGE_CONFIGS = "pkg://cnmp_cli.conf"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _register_model_defaults() -> None:
    """The ``model`` group's default option ``cnmp`` is ModelConfig's own defaults (one copy of them)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="model", name="cnmp", node=ModelConfig().model_dump())


_register_model_defaults()  # at import: the multirun app (sweep.py) composes without compose_config


class TaskConfig(_Strict):
    name: str = Field(description="task name, as recorded in the dataset")
    dataset: str = Field(description="HDF5 demonstration file")


class TrainerConfig(_Strict):
    steps: int = Field(strict=True, default=20000, ge=1)
    batch_size: int = Field(strict=True, default=32, ge=1)
    lr: float = Field(1e-3, gt=0)
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    lr_min: float = Field(1e-5, ge=0)
    beta_nll: float = Field(0.0, ge=0, le=1, description="beta-NLL weight sigma^(2 beta); 0: the plain NLL")
    expert_loss: Literal["mixture", "cnep"] = Field(
        "mixture",
        description="model.experts > 1: 'mixture', each sample's NLL under the experts' mixture, the gate "
        "learning their responsibilities; 'cnep', CNEP's gate-weighted NLL (with the entropy terms)",
    )
    gate_batch_entropy: float = Field(
        0.0, ge=0, description="model.experts > 1: weight of the batch's mean gate entropy (all experts used)"
    )
    gate_sample_entropy: float = Field(
        0.0, ge=0, description="model.experts > 1: weight of each sample's gate entropy (the gate decides)"
    )
    grad_clip: float | None = Field(None, gt=0, description="max gradient norm; null: no clipping")
    weight_decay: float = Field(0.0, ge=0, description="AdamW's decoupled weight decay; 0: plain Adam")
    n_min: int = Field(
        strict=True,
        default=1,
        ge=0,
        description="fewest observations per sample (0: some predict from gamma alone)",
    )
    n_max: int = Field(
        strict=True,
        default=5,
        ge=1,
        description="most observations per sample; each sample draws n in [n_min, n_max]",
    )
    n_targets: int = Field(strict=True, default=16, ge=1, description="query points per sample")
    channel_subset_prob: float = Field(
        0.3, ge=0, le=1, description="chance that an observation shows a random subset of SM channels"
    )
    obs_noise: float = Field(
        0.0,
        ge=0,
        description="std of Gaussian noise added to the observations' SM values in training (network "
        "units; targets stay exact): the model learns to map an observation off the demos to the nearest "
        "demonstrated behaviour; 0: none",
    )
    bend_noise: float = Field(
        0.0,
        ge=0,
        description="std of the height of a smooth bump (width bend_width in phase, network units) added to "
        "each training sample's demo around its first observation, observations and targets alike: the model "
        "learns to pass through an observation off the demos and to return to the nearest demonstrated "
        "behaviour away from it; 0: none",
    )
    bend_nearest: bool = Field(
        False,
        strict=True,
        description="with bend_noise: each bent sample becomes the demo nearest to its bent observation (in "
        "the dims it shows, and the task parameters), bent through it, so that an observation between two "
        "modes is labelled with the nearer one (on a task whose demos each have their own parameters it "
        "mostly keeps the sample's own); false: the sample's own demo",
    )
    bend_width: float = Field(
        0.1,
        gt=0,
        description="with bend_noise: the std in phase of the bump (how soon the bent demo returns)",
    )
    val_every: int = Field(strict=True, default=500, ge=1)
    patience: int | None = Field(
        None,
        ge=1,
        strict=True,
        description="stop early after this many validations without a new best val_mae of the trained "
        "network (null: run every step); the learning-rate schedule stays that of trainer.steps, so an "
        "early stop keeps the best model the full run had by then",
    )
    val_condition_at: list[float] = Field(
        default_factory=lambda: [0.0],
        min_length=1,
        description="where each validation demo is conditioned for val_mae, which picks the best "
        "checkpoint: fractions in [0, 1] of its length (its samples there, every SM channel shown); give "
        "the phases at which the task's runs are given points, e.g. [0, 1] for a start and a goal",
    )
    seed: int = Field(strict=True, default=0, ge=0)
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    resume: str | None = Field(None, description="a run folder to continue")
    loggers: list[str] = Field(
        default_factory=lambda: ["csv"], description="csv (metrics.csv), tensorboard, mlflow"
    )
    checkpoint_every: int = Field(strict=True, default=1000, ge=1)

    @model_validator(mode="after")
    def _consistent(self) -> TrainerConfig:
        if self.n_min > self.n_max:
            raise ValueError(f"trainer.n_min={self.n_min} is above trainer.n_max={self.n_max}")
        if self.lr_min > self.lr:
            raise ValueError(f"trainer.lr_min={self.lr_min} is above trainer.lr={self.lr}")
        if any(not 0.0 <= p <= 1.0 for p in self.val_condition_at):
            raise ValueError(f"trainer.val_condition_at={self.val_condition_at}: expected phases in [0, 1]")
        return self


class Config(_Strict):
    task: TaskConfig
    model: ModelConfig = ModelConfig()
    trainer: TrainerConfig = TrainerConfig()
    run_dir: str = "runs"


def validate(raw: dict, where: str) -> Config:
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        value = err.get("input")
        if err["type"] == "extra_forbidden":
            section = ".".join(str(p) for p in err["loc"][:-1])
            allowed = _allowed_keys(section)
            raise CnmpError(f"{where}: unknown key {key!r}, expected one of {', '.join(allowed)}") from exc
        if err["type"] == "value_error":  # a check across keys: its message names them
            raise CnmpError(f"{where}: {err['msg'].removeprefix('Value error, ')}") from exc
        raise CnmpError(f"{where}: {key}={value!r}: {err['msg']}") from exc


def _allowed_keys(section: str) -> list[str]:
    model: type[BaseModel] = Config
    for part in filter(None, section.split(".")):
        model = model.model_fields[part].annotation  # type: ignore[assignment]
    return [f"{section}.{k}" if section else k for k in model.model_fields]


def user_config_dir(config_dir: Path | None = None) -> Path | None:
    """The user's config folder layered over the packaged one: ``config_dir``, else ``./conf`` if present;
    None where that is the packaged folder itself (``cnmp`` run at the top of its own checkout)."""
    if config_dir is not None:
        config_dir = Path(config_dir).resolve()
        if not config_dir.is_dir():
            raise CnmpError(f"--config-dir {config_dir}: no such folder, expected a Hydra config folder")
        return None if config_dir == CONF_DIR else config_dir
    local = Path("conf").resolve()
    return local if local.is_dir() and local != CONF_DIR else None


def expand_data(overrides: list[str], user: Path | None = None) -> list[str]:
    """``data=FILE`` trains on any demo file without a task config: it stands for ``task=file`` (the packaged
    defaults, none of a built-in task's overrides; unless ``task=`` is given too), ``task.dataset=FILE`` and
    ``task.name=`` the task the file was recorded or imported as (its stem when it names none).

    ``task.dataset=FILE`` without ``task=`` takes the config of the task the file records where there is one
    (a ``task/`` option, packaged or in ``user``'s folder, whose ``task.name`` is the recorded one:
    ``_task_option``), else it is read as ``data=FILE``: never the default task's tuning for another task's
    file. A file name with characters of Hydra's grammar (``,``, ``[``, spaces)
    may be given quoted (``data='a,b.h5'``) or, when the file exists, as it is."""
    out = []
    for item in overrides:
        key = item.split("=", 1)[0]
        if key not in ("data", "task.dataset"):
            out.append(item)
            continue
        path = Path(override_value(item))
        if key == "task.dataset":
            out.append(f"task.dataset={hydra_string(str(path))}" if path.is_file() else item)
            continue
        out += [f"task.dataset={hydra_string(str(path))}", f"task.name={hydra_string(recorded_task(path))}"]
    if any(item.startswith("task=") for item in overrides):
        return out
    if any(item.startswith("data=") for item in overrides):
        return ["task=file", *out]
    given = [override_value(i) for i in out if i.startswith("task.dataset=")]
    dataset = given[-1] if given else None  # the last one, as Hydra takes it
    if dataset is None or not Path(dataset).is_file():
        return out  # the default task; a missing file is train's one error line
    name = _recorded_name(Path(dataset), "task.dataset")
    if name is not None and (option := _task_option(name, user, dataset)) is not None:
        return [f"task={option}", *out]
    named = any(item.startswith("task.name=") for item in out)
    stem = hydra_string(name or Path(dataset).stem)
    return ["task=file", *out, *([] if named else [f"task.name={stem}"])]


def override_value(item: str) -> str:
    """The value of ``key=value`` as Hydra reads it (quotes removed); the text as typed where Hydra reads
    no single string there (``a,b.h5`` is a sweep to it, ``x[1].h5`` an error): it may name a file."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    text = item.split("=", 1)[1]
    try:
        value = OverridesParser.create().parse_override(item).value()
    except Exception:  # Hydra's grammar errors
        return text
    return value if isinstance(value, str) else text


def hydra_string(value: str) -> str:
    """``value`` written so that Hydra's override grammar reads it back unchanged: as it is where it can
    and it holds no space, else single-quoted; a CnmpError when neither reads back (a backslash before a
    quote)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    quoted = "'" + value.replace("'", "\\'") + "'"
    for written in (quoted,) if any(c.isspace() for c in value) else (value, quoted):
        try:
            if parser.parse_override(f"k={written}").value() == value:
                return written
        except Exception:  # Hydra's grammar errors
            continue
    raise CnmpError(f"{value}: a name Hydra's override grammar cannot read back; rename it")


def _task_option(name: str, user: Path | None, dataset: str) -> str | None:
    """The ``task/`` option that trains files recorded as task ``name``: among the options whose
    ``task.name`` is ``name``, the config's default task (``user``'s ``config.yaml`` may pick its own), else
    the one called ``name``, else the only one; None when there is none, a CnmpError when several could.
    (Each option's ``task.name`` is read as its file writes it, not through defaults lists.)"""
    import yaml

    folders = [CONF_DIR / "task"] + ([user / "task"] if user is not None else [])
    files = {p.stem: p for folder in folders for p in sorted(folder.glob("*.yaml"))}  # the user's win
    named = []
    for option, path in sorted(files.items()):
        try:
            with path.open(encoding="utf-8") as fh:
                task = (yaml.safe_load(fh) or {}).get("task", {})
        except yaml.YAMLError as exc:  # a user's broken option is not passed over for the packaged one
            raise CnmpError(f"config: {yaml_error(exc)}") from None
        except UnicodeDecodeError:
            raise CnmpError(f"config: {path}: not text (binary data), expected YAML") from None
        except AttributeError:
            continue  # not a plain task file: Hydra reports it if it is chosen
        if isinstance(task, dict) and task.get("name") == name:
            named.append(option)
    for choice in (_default_task(user), name):
        if choice in named:
            return choice
    if len(named) > 1:
        raise CnmpError(
            f"task.dataset={dataset}: records task {name!r}, which the task options {', '.join(named)} all "
            "train; expected task=OPTION to choose one"
        )
    return named[0] if named else None


def _default_task(user: Path | None) -> str | None:
    """The ``task`` option that ``config.yaml``'s defaults list picks (``user``'s where it has one)."""
    import yaml

    path = user / "config.yaml" if user is not None and (user / "config.yaml").is_file() else None
    try:
        config = yaml.safe_load((path or CONF_DIR / "config.yaml").read_text()) or {}
    except yaml.YAMLError:
        return None  # Hydra reports a broken config.yaml
    defaults = config.get("defaults", []) if isinstance(config, dict) else []
    picked = [d["task"] for d in defaults if isinstance(d, dict) and "task" in d]
    return str(picked[-1]) if picked else None


def config_options(group: str, user: Path | None = None) -> list[str]:
    """The choices of a config group (``task``): the packaged configs and those in ``user``'s folder."""
    folders = [CONF_DIR / group] + ([user / group] if user is not None else [])
    return sorted({p.stem for folder in folders for p in folder.glob("*.yaml")})


def recorded_task(path: Path) -> str:
    """The task name a demo file records in ``/data``'s ``task`` attribute (its stem when none)."""
    if not path.exists():
        raise CnmpError(f"data={path}: no such file, expected an HDF5 demonstration file")
    return _recorded_name(path, "data") or path.stem


def _recorded_name(path: Path, key: str) -> str | None:
    """The task name ``path``'s ``/data`` records, None when it records none; a CnmpError naming ``key``
    when the file is not HDF5."""
    import json

    import h5py

    try:
        with h5py.File(path, "r") as f:
            raw = f["data"].attrs.get("task") if "data" in f else None
    except OSError as exc:
        raise CnmpError(f"{key}={path}: not a readable HDF5 file ({exc})") from None
    try:
        name = json.loads(raw).get("name") if raw is not None else None
    except (json.JSONDecodeError, AttributeError):
        name = None
    return str(name) if name else None


def compose_config(overrides: list[str], config_dir: Path | None = None) -> tuple[Config, dict]:
    """Compose ``config.yaml`` with Hydra ``overrides`` and validate it: (Config, the plain dict).

    The packaged configs, with ``config_dir`` (or ``./conf``) layered over them; ``data=FILE`` is
    ``expand_data``'s."""
    user = user_config_dir(config_dir)
    for item in overrides:
        if "=" in item and not item.split("=", 1)[0].strip().lstrip("+~"):
            raise CnmpError(f"{item}: an override without a key, expected KEY=VALUE (e.g. trainer.steps=10)")
    overrides = expand_data(list(overrides), user)
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from hydra.types import RunMode
    from omegaconf.errors import OmegaConfBaseException

    search = create_config_search_path(PACKAGE_CONFIGS)
    if user is not None:
        search.prepend("user", f"file://{user}")
    running = GlobalHydra.instance()
    outer = running.hydra if running.is_initialized() else None  # a sweep's job composes inside Hydra's app
    running.clear()
    hydra = None
    try:
        hydra = Hydra.create_main_hydra2(task_name="cnmp", config_search_path=search)
        cfg = hydra.compose_config(
            "config", list(overrides), run_mode=RunMode.RUN, with_log_configuration=False
        )
        with open_dict(cfg):
            del cfg["hydra"]  # Hydra's own settings (sweep folders): the multirun app reads them
        raw = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except (HydraException, OmegaConfBaseException) as exc:
        options = hydra.config_loader.get_group_options if hydra is not None else None
        raise CnmpError(f"config: {_explain(exc, user, options)}") from exc
    except yaml.YAMLError as exc:  # a config file of the user's that is not YAML
        raise CnmpError(f"config: {yaml_error(exc)}") from None
    except UnicodeDecodeError:
        raise CnmpError(f"config: a file in {user or CONF_DIR} is binary data, expected YAML") from None
    finally:
        running.clear()
        if outer is not None:
            running.initialize(outer)
    return validate(raw, "config"), raw  # type: ignore[arg-type]


def merge_overrides(raw: dict, overrides: list[str], where: str) -> tuple[Config, dict]:
    """Apply ``key=value`` overrides to a saved config (a resumed run): (Config, the plain dict)."""
    base = OmegaConf.create(raw)
    OmegaConf.set_struct(base, True)
    try:
        merged = OmegaConf.merge(base, OmegaConf.from_dotlist([o.lstrip("+") for o in overrides]))
    except Exception as exc:  # omegaconf raises several types for bad keys
        raise CnmpError(f"{where}: {first_line(exc)}") from exc
    plain = OmegaConf.to_container(merged, resolve=True)
    return validate(plain, where), plain  # type: ignore[arg-type]


def _explain(exc: Exception, user: Path | None, options: Callable[[str], list[str]] | None = None) -> str:
    """Hydra's complaint, with what is allowed instead (a group's choices: ``options``, Hydra's own list,
    which knows its plugins' groups, ``hydra/launcher``; else the config folders')."""
    text = first_line(exc)
    if match := re.search(r"Could not override '([^']+)'", text):
        key = match.group(1)
        if key.startswith("hydra."):  # a launcher's key, with another launcher (basic) chosen
            return (
                f"unknown key {key!r} in Hydra's settings; a launcher's keys need it chosen first "
                "(hydra/launcher=joblib for hydra.launcher.n_jobs)"
            )
        section = key.rsplit(".", 1)[0] if "." in key else ""
        try:
            allowed = _allowed_keys(section)
        except (KeyError, AttributeError):
            allowed = list(Config.model_fields)
        allowed += [] if "." in key else ["data"]  # data=FILE on the command line: expand_data's
        return f"unknown key {key!r}, expected one of {', '.join(allowed)}"
    missing = text.startswith("Missing mandatory value")  # a ??? left: task=file without data=FILE
    if missing and (match := re.search(r"full_key: ([\w.]+)", str(exc))):
        return f"{match.group(1)} is not set, expected data=FILE (the demo file to train on)"
    needs = re.search(r"In '([^']+)': Could not (?:find|load) '([^']+)'", text)
    if needs and needs.group(1) not in ("config", "hydra/config"):  # a chosen option's own defaults
        extra = " (the slurm extra: pip install 'cnmp[slurm]')" if "submitit" in needs.group(2) else ""
        return f"{needs.group(1)} needs {needs.group(2)}, which is not installed{extra}"
    if match := re.search(r"Could not find '([^']+)/([^'/]+)'", text):
        group = match.group(1)
        choices = options(group) if options is not None else config_options(group, user)
        if not choices and "/" in group:  # task=sub/x: the group is the first part
            group, rest = match.group(1).split("/", 1)
            name = f"{rest}/{match.group(2)}"
            choices = options(group) if options is not None else config_options(group, user)
            return f"{group}={name} does not exist, expected one of {', '.join(sorted(choices))}"
        return f"{group}={match.group(2)} does not exist, expected one of {', '.join(sorted(choices))}"
    return f"{text} (groups and keys are in {CONF_DIR}{' and ' + str(user) if user else ''})"


def yaml_error(exc: yaml.YAMLError) -> str:
    """One line for a YAML parse error: the file, the line and what was expected."""
    mark = getattr(exc, "problem_mark", None)
    where = f"{mark.name}, line {mark.line + 1}" if mark is not None else "a config file"
    problem = getattr(exc, "problem", None) or first_line(exc)
    return f"{where}: not valid YAML ({getattr(exc, 'context', None) or 'parsing'}: {problem})"


def first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
