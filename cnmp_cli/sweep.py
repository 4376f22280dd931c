"""Hydra multirun sweeps over the training config: one training per point of the sweep.

    cnmp train -m model.hidden=64,128,256 trainer.lr=0.001,0.0003          # local, one after the other
    cnmp train -m model.hidden=64,128 hydra/launcher=joblib hydra.launcher.n_jobs=2   # parallel processes
    cnmp train -m model.hidden=64,128,256 hydra/launcher=cnmp_slurm          # SLURM, with submitit

(``cnmp train -m ...`` runs ``python -m cnmp_cli.sweep -m ...``, a ``@hydra.main`` app on the packaged
``conf/``, or on the user's folder with the packaged one behind it: ``sweep_app_arguments``.) Hydra expands
the sweep and launches the jobs; each job composes its own overrides as ``cnmp train OVERRIDES`` would
(``compose_config``: the user's files over the packaged ones, ``data=FILE`` and a file's recorded task), so
a sweep over files trains each with its own task's config. Each job writes its run folder as ``cnmp train``
does; Hydra's own logs and a ``sweep.csv`` of every job's overrides and best validation error go to
``runs/sweeps/<stamp>/`` (``run_dir``).
"""

from __future__ import annotations

import csv
import fcntl
import math
from pathlib import Path

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from cnmp_cli.config import CONF_DIR, compose_config, first_line, hydra_string
from cnmp_cli.errors import CnmpError
from cnmp_cli.sweep_table import markdown

PRIMARY = "main"  # the provider Hydra names the app's own folder (--config-path)
DATA = "+data="  # data=FILE reaches the sweep app as +data=FILE: a key its own config lacks


def check_sweep(overrides: list[str], config_dir: Path | None = None) -> int:
    """Validate every value of every swept key (the others at their first value) before launching, so
    that a bad key or value, or a missing demo file, is one clear error, not one per job; returns the
    number of jobs."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from cnmp_cli.data.format import require_file

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except Exception as exc:  # Hydra's grammar errors
        hint = "quote a value that holds , [ ] or = (key='a,b.h5')"
        raise CnmpError(f"-m {' '.join(overrides)}: {str(exc).splitlines()[0]}; {hint}") from None
    own = [o for o in parsed if not o.key_or_group.startswith("hydra")]
    try:
        choices = [list(o.sweep_string_iterator()) if o.is_sweep_override() else [o.input_line] for o in own]
    except HydraException as exc:  # glob(...) reads the config groups, which are not loaded here
        raise CnmpError(f"-m {' '.join(overrides)}: {first_line(exc)}; expected the values listed") from None
    keys = [o.get_key_element() for o in own]

    def line(k: int, value: str) -> str:
        return value if not own[k].is_sweep_override() else f"{keys[k]}={value}"

    first = [line(k, c[0]) for k, c in enumerate(choices)]
    settings = [  # composed with the first point: a launcher that does not exist, hydra/launcher=...
        o.input_line for o in parsed if o.key_or_group.startswith("hydra") and not o.is_sweep_override()
    ]
    points = [first + settings] + [
        first[:k] + [line(k, value)] + first[k + 1 :]
        for k, values in enumerate(choices)
        for value in values[1:]
    ]
    for dataset in dict.fromkeys(compose_config(point, config_dir)[0].task.dataset for point in points):
        require_file(dataset)
    return math.prod(len(values) for values in choices)


def sweep_app_arguments(user: Path | None, overrides: list[str]) -> list[str]:
    """The sweep app's arguments before ``overrides`` that layer ``user``'s config folder over the packaged
    one, as ``compose_config`` does: the user's is the app's own (its ``config.yaml`` wins, and so do Hydra's
    settings in it), the packaged one joins the search path behind it. Where the user's ``config.yaml`` has
    no ``hydra:`` settings, the packaged ones are given (logs and ``sweep.csv`` under
    ``${run_dir}/sweeps/``), less those that ``overrides`` set."""
    if user is None:
        return []
    folders = ["--config-path", str(user), "--config-dir", str(CONF_DIR)]
    theirs = user / "config.yaml"
    if not theirs.is_file() or "hydra" in (yaml.safe_load(theirs.read_text()) or {}):
        return folders
    packaged = yaml.safe_load((CONF_DIR / "config.yaml").read_text())["hydra"]  # as written: ${run_dir}
    settings = [
        f"hydra.{group}.{key}={hydra_string(str(value).lower() if isinstance(value, bool) else str(value))}"
        for group, values in packaged.items()
        for key, value in values.items()
        if not any(o.lstrip("+").startswith(f"hydra.{group}.{key}=") for o in overrides)
    ]
    return folders + settings


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def main(cfg: DictConfig) -> float:
    """One job of the sweep: compose its overrides as ``cnmp train`` does, train, append to sweep.csv;
    returns the best val_mae. (``cfg``, Hydra's composition, gives only the sweep's folders.)"""
    from cnmp_cli.train import train

    hc = HydraConfig.get()  # read before compose_config, which builds and clears a Hydra of its own
    table = Path(hc.sweep.dir) / "sweep.csv"
    job = hc.job.num
    user = [
        s.path.removeprefix("file://")
        for s in hc.runtime.config_sources
        if s.provider == PRIMARY and s.path.removeprefix("file://") != str(CONF_DIR)
    ]
    overrides = [o.replace(DATA, "data=", 1) if o.startswith(DATA) else o for o in hc.overrides.task]
    try:
        checked, raw = compose_config(overrides, Path(user[0]) if user else None)
        result = train(checked, raw, overrides)
    except CnmpError as exc:
        raise SystemExit(f"error: {exc}") from None
    with table.open("a", newline="") as fh:  # jobs may run in parallel: one locked append each
        fcntl.flock(fh, fcntl.LOCK_EX)
        writer = csv.writer(fh)
        if fh.tell() == 0:
            writer.writerow(["job", "overrides", "best_val_mae", "best_step", "wall_s", "run_dir"])
        writer.writerow(
            [
                job,
                " ".join(overrides),
                f"{result.best_val_mae:.6g}",
                result.best_step,
                f"{result.wall_s:.1f}",
                result.run_dir,
            ]
        )
        fh.flush()
        table.with_suffix(".md").write_text(markdown([table]))  # the table so far, under the same lock
    return result.best_val_mae


if __name__ == "__main__":
    main()
