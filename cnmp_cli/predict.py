"""``predict``: condition a trained CNMP on observations and predict the whole trajectory.

Conditions are given in the user's units on any subset of the SM channels, at phase t in [0, 1].
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli import run as run_folder
from cnmp_cli.data.format import Channel, Demo, DemoSet, load_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.checkpoint import ModelSpec, load_checkpoint
from cnmp_cli.model.cnmp import CNMP
from cnmp_cli.model.frozen import Conditioning, FrozenCNMP
from cnmp_cli.outputs import ERRORS, PREDICTION, claim

COND_GRAMMAR = "t=PHASE,CHANNEL=VALUE[,CHANNEL=[V1,V2,...]]..., e.g. t=0.2,x=0.2,y=-0.37"


@dataclass
class Observation:
    """One condition: SM values of some channels (name -> (dim,)) at phase ``t`` in [0, 1]."""

    t: float
    values: dict[str, np.ndarray]

    @classmethod
    def start_of(cls, demo, channels: list[Channel]) -> Observation:
        """A demo's first sample of ``channels``, at t = 0."""
        return cls.at(demo, channels, 0.0)

    @classmethod
    def at(cls, demo, channels: list[Channel], fraction: float) -> Observation:
        """A demo's sample of ``channels`` at ``fraction`` in [0, 1] of its length (the nearest one), at
        its phase."""
        i = demo.index_at(fraction)
        values = {c.name: np.asarray(demo.obs[c.name][i], dtype=np.float64) for c in channels}
        return cls(float(demo.phase()[i]), values)


@dataclass
class Prediction:
    """The predicted Gaussian at phases ``t`` (m,): ``mean`` and ``std`` (m, D), in the user's units."""

    t: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    channels: list[Channel]

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std (m, dim) of one channel."""
        start = 0
        for c in self.channels:
            if c.name == name:
                return self.mean[:, start : start + c.dim], self.std[:, start : start + c.dim]
            start += c.dim
        raise CnmpError(
            f"unknown channel {name!r}, expected one of {', '.join(c.name for c in self.channels)}"
        )

    def columns(self) -> list[str]:
        names = [c.name if c.dim == 1 else f"{c.name}_{i}" for c in self.channels for i in range(c.dim)]
        return ["t"] + [f"{n}_mean" for n in names] + [f"{n}_std" for n in names]

    def save(self, path: str | Path, force: bool = False) -> Path:
        """Write HDF5 (.h5/.hdf5), CSV (.csv) or NumPy (.npz), by the suffix; a file of another kind is
        replaced only with ``force``."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".h5", ".hdf5", ".csv", ".npz"):
            raise CnmpError(f"--out {path}: unknown suffix {path.suffix!r}, expected .h5, .csv or .npz")
        claim(path, PREDICTION, force, remove=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        if suffix in (".h5", ".hdf5"):
            with h5py.File(path, "w") as f:
                f.attrs["format"] = PREDICTION
                f.attrs["channels"] = json.dumps([c.to_json() for c in self.channels])
                f["t"], f["mean"], f["std"] = self.t, self.mean, self.std
        elif suffix == ".csv":
            with path.open("w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(self.columns())
                writer.writerows(np.column_stack([self.t, self.mean, self.std]).tolist())
        elif suffix == ".npz":
            np.savez(
                path,
                t=self.t,
                mean=self.mean,
                std=self.std,
                channels=json.dumps([c.to_json() for c in self.channels]),
            )
        return path


def _split_top_level(text: str) -> list[str]:
    """Split on commas that are not inside [...]."""
    parts, depth, current = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += ch
    parts.append(current)
    return [p.strip() for p in parts if p.strip()]


def _parse_values(text: str, what: str) -> np.ndarray:
    body = text.strip()
    if body.startswith("[") and body.endswith("]"):
        body = body[1:-1]
    try:
        values = np.array([float(v) for v in re.split(r"[,\s]+", body.strip()) if v], dtype=np.float64)
    except ValueError as exc:
        raise CnmpError(f"{what}: {text!r} is not a number or a [list] of numbers") from exc
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise CnmpError(f"{what}: {text!r} must hold finite numbers")
    return values


def _assign(text: str, channels: list[Channel], what: str) -> dict[str, np.ndarray]:
    """Parse ``name=value`` pairs against ``channels``: name -> (dim,)."""
    by_name = {c.name: c for c in channels}
    values: dict[str, np.ndarray] = {}
    for part in _split_top_level(text):
        if "=" not in part:
            raise CnmpError(f"{what}: {part!r} is not NAME=VALUE; expected {COND_GRAMMAR}")
        name, raw = (s.strip() for s in part.split("=", 1))
        if name in values:
            raise CnmpError(f"{what}: {name} is given twice")
        if name not in by_name:
            raise CnmpError(f"{what}: unknown channel {name!r}, expected one of {', '.join(by_name)}")
        vals = _parse_values(raw, f"{what}: {name}")
        if vals.size != by_name[name].dim:
            raise CnmpError(f"{what}: {name} has {vals.size} values, expected {by_name[name].dim}")
        values[name] = vals
    return values


def parse_condition(text: str, channels: list[Channel]) -> Observation:
    """``"t=0.2,x=0.2,y=-0.37"`` -> Observation. Raises CnmpError naming the bad part and the grammar."""
    where = f"--cond {text}"
    pairs = _split_top_level(text)
    t_parts = [p for p in pairs if p.split("=", 1)[0].strip() == "t"]
    if len(t_parts) != 1:
        raise CnmpError(f"{where}: needs exactly one t=PHASE; expected {COND_GRAMMAR}")
    t = float(_parse_values(t_parts[0].split("=", 1)[1], f"{where}: t")[0])
    if not 0.0 <= t <= 1.0:
        raise CnmpError(f"{where}: t={t} is outside [0, 1] (t is the phase of the movement)")
    rest = ",".join(p for p in pairs if p not in t_parts)
    values = _assign(rest, channels, where)
    if not values:
        raise CnmpError(f"{where}: names no channel; expected {COND_GRAMMAR}")
    return Observation(t, values)


def parse_params(text: str, channels: list[Channel]) -> np.ndarray:
    """``"h_o=3,h_w=3"`` -> gamma (P,), every param channel given."""
    values = _assign(text, channels, f"--params {text}")
    missing = [c.name for c in channels if c.name not in values]
    if missing:
        raise CnmpError(f"--params {text}: missing {', '.join(missing)}")
    return np.concatenate([values[c.name] for c in channels]).astype(np.float32)


def read_conditions(path: str | Path, channels: list[Channel]) -> list[Observation]:
    """A CSV with a header ``t,<channel>[_i]...`` (empty cells are unobserved), one condition per row."""
    path = Path(path)
    if not path.exists():
        raise CnmpError(f"--cond-file {path}: no such file")
    if path.is_dir():
        raise CnmpError(f"--cond-file {path}: is a folder, expected a CSV file t,<channel>,...")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            rows, header = list(reader), reader.fieldnames or []
    except (UnicodeDecodeError, csv.Error) as exc:
        raise CnmpError(f"--cond-file {path}: not a CSV text file ({exc})") from None
    columns = {c.name: [c.name] if c.dim == 1 else [f"{c.name}_{k}" for k in range(c.dim)] for c in channels}
    known = {"t"} | {k for keys in columns.values() for k in keys}
    unknown = [k for k in header if k not in known]  # the header first: a typo is named, not its channel
    if unknown:
        raise CnmpError(
            f"{path}: unknown column {unknown[0]!r}, expected t and {', '.join(sorted(known - {'t'}))}"
        )
    out = []
    for i, row in enumerate(rows, start=2):
        pairs = [f"t={row.get('t', '')}"]
        for name, keys in columns.items():
            cells = [(row.get(k) or "").strip() for k in keys]
            if all(cells):
                pairs.append(f"{name}=[{','.join(cells)}]")
            elif any(cells):
                raise CnmpError(f"{path}:{i}: channel {name} is partly given, expected all of {keys} or none")
        try:
            out.append(parse_condition(",".join(pairs), channels))
        except CnmpError as exc:
            raise CnmpError(f"{path}:{i}: {exc}") from exc
    if not out:
        raise CnmpError(f"--cond-file {path}: holds no conditions")
    return out


class Predictor:
    """A trained CNMP for conditioning and prediction, in the user's units."""

    def __init__(self, model: CNMP, spec: ModelSpec, run_dir: Path | None = None) -> None:
        self.model = model.eval()
        self.spec = spec
        self.run_dir = run_dir
        self._offsets = spec.offsets
        self.frozen = FrozenCNMP(self.model)

    def __getstate__(self) -> dict:
        """For a worker process: the model and spec; the frozen path is rebuilt there from the model."""
        return {"model": self.model, "spec": self.spec, "run_dir": self.run_dir}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["model"], state["spec"], state["run_dir"])

    @classmethod
    def load(cls, run: str | Path, device: str = "cpu") -> Predictor:
        """The best model of a run folder (or of the newest run under ``run``)."""
        found = run_folder.find_run(run)
        return cls.from_checkpoint(found / run_folder.BEST, found, device)

    @classmethod
    def from_checkpoint(cls, stem: Path, run_dir: Path | None = None, device: str = "cpu") -> Predictor:
        model, spec, _, _ = load_checkpoint(stem, device=device)
        return cls(model, spec, run_dir)

    @property
    def channels(self) -> list[Channel]:
        return self.spec.sm_channels

    def _normalize(self, obs: Observation, gamma: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """One observation under gamma (P,) in network units -> y and mask (D,) in network units, y zero
        where unobserved."""
        D = self.spec.config.sm_dim
        values = np.zeros(D, dtype=np.float32)
        mask = np.zeros(D, dtype=np.float32)
        for k, c in enumerate(self.spec.sm_channels):
            if c.name in obs.values:
                sl = slice(self._offsets[k], self._offsets[k + 1])
                values[sl] = obs.values[c.name]
                mask[sl] = 1.0
        return self.spec.norm.sm(values, obs.t, gamma) * mask, mask

    def _check_inputs(self, params, image) -> None:
        spec = self.spec
        if spec.param_channels and params is None:
            raise CnmpError(
                f"this model needs --params {','.join(c.name + '=...' for c in spec.param_channels)}"
            )
        if spec.image_channel is not None and image is None:
            raise CnmpError(
                f"this model needs an image for channel {spec.image_channel.name!r} (e.g. --demo NAME)"
            )

    def condition(
        self,
        conditions: list[Observation] = (),
        params: np.ndarray | None = None,
        image: np.ndarray | None = None,
    ) -> Conditioned:
        """A conditioning to add observations to one at a time (the control loop's O(1) update)."""
        self._check_inputs(params, image)
        spec = self.spec
        gamma = None
        if params is not None and spec.param_channels:
            gamma = spec.norm.params(params)
        live = Conditioned(self, self.frozen.condition(self.frozen.context(gamma, image)), gamma)
        if conditions:
            y, mask = zip(*(self._normalize(obs, gamma) for obs in conditions), strict=True)
            live.conditioning.add_many(np.array([obs.t for obs in conditions]), np.stack(y), np.stack(mask))
        return live

    def predict(
        self,
        conditions: list[Observation],
        t: np.ndarray | int = 200,
        params: np.ndarray | None = None,
        image: np.ndarray | None = None,
        sigma_lw: float | None = None,
    ) -> Prediction:
        """Condition on ``conditions`` and predict at phases ``t`` ((m,) array, or a count over [0, 1]).

        ``params`` (P,) are the task parameters gamma, ``image`` (H, W[, C]) uint8 the image channel;
        ``sigma_lw`` changes the aggregation width at query time (math.inf: the plain mean).
        """
        if not conditions:
            raise CnmpError("no condition given, expected at least one (e.g. --cond t=0,x=0,y=0.1)")
        return self.condition(conditions, params, image).predict(t, sigma_lw=sigma_lw)


class Conditioned:
    """A predictor conditioned on a set of observations that can grow and shrink, in the user's units."""

    def __init__(self, predictor: Predictor, conditioning: Conditioning, gamma: np.ndarray | None) -> None:
        self.predictor = predictor
        self.conditioning = conditioning
        self.gamma = gamma  # (P,) in network units, or None

    def add(self, obs: Observation) -> int:
        """Condition on ``obs`` too; returns a handle for ``remove``."""
        return self.conditioning.add(obs.t, *self.predictor._normalize(obs, self.gamma))

    def remove(self, handle: int) -> None:
        self.conditioning.remove(handle)

    def predict(
        self, t: np.ndarray | int = 200, now: Observation | None = None, sigma_lw: float | None = None
    ) -> Prediction:
        """Predict at phases ``t``; ``now`` is an observation counted in this call only."""
        spec = self.predictor.spec
        query = np.linspace(0.0, 1.0, t) if isinstance(t, int) else np.asarray(t, dtype=np.float64)
        width = spec.config.sigma_lw if sigma_lw is None else sigma_lw
        width = None if width is None or math.isinf(width) else width
        conditioning = self.conditioning
        extra = None
        handle = None
        if now is not None:
            if width is None:
                extra = conditioning.encode(now.t, *self.predictor._normalize(now, self.gamma))
            else:
                handle = self.add(now)
        try:
            mu, sigma = conditioning.predict(query, extra, width)
        finally:
            if handle is not None:
                self.remove(handle)
        mean, std = spec.norm.sm_back(mu, sigma, query, self.gamma)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
            raise CnmpError("the model predicted NaN or Inf; the checkpoint may be corrupt")
        return Prediction(query, mean.astype(np.float64), std.astype(np.float64), list(spec.sm_channels))


class Ensemble:
    """Several CNMPs trained on the same data (other training seeds) that predict as one: the moment-matched
    Gaussian of their equally weighted mixture, mean = the members' mean of mu and variance = the mean of
    (sigma^2 + mu^2) less mean^2 (deep ensembles, Lakshminarayanan et al. 2017). It conditions, predicts and
    drives ``cnmp execute`` wherever a ``Predictor`` does, at the members' summed cost."""

    def __init__(self, members: list[Predictor]) -> None:
        first = members[0]
        for other in members[1:]:
            mine, theirs = first.spec, other.spec
            if (mine.sm_channels, mine.param_channels, mine.image_channel) != (
                theirs.sm_channels,
                theirs.param_channels,
                theirs.image_channel,
            ):
                raise CnmpError(
                    f"{other.run_dir}: an ensemble member has other channels than {first.run_dir}, "
                    "expected runs trained on the same data"
                )
        self.members = members
        self.spec = first.spec
        self.run_dir = first.run_dir

    @property
    def channels(self) -> list[Channel]:
        return self.spec.sm_channels

    def condition(
        self,
        conditions: list[Observation] = (),
        params: np.ndarray | None = None,
        image: np.ndarray | None = None,
    ) -> EnsembleConditioned:
        """Every member conditioned on the same observations (see ``Predictor.condition``)."""
        return EnsembleConditioned([m.condition(conditions, params, image) for m in self.members])

    predict = Predictor.predict  # conditions through ``self.condition``, then predicts


class EnsembleConditioned:
    """An ensemble's members conditioned alike; observations are added to and removed from all at once."""

    def __init__(self, members: list[Conditioned]) -> None:
        self.members = members
        self._handles: dict[int, list[int]] = {}
        self._next = 0

    def add(self, obs: Observation) -> int:
        self._next += 1
        self._handles[self._next] = [m.add(obs) for m in self.members]
        return self._next

    def remove(self, handle: int) -> None:
        for member, own in zip(self.members, self._handles.pop(handle), strict=True):
            member.remove(own)

    def predict(
        self, t: np.ndarray | int = 200, now: Observation | None = None, sigma_lw: float | None = None
    ) -> Prediction:
        """The mixture's mean and std (m, D) at phases ``t`` (see ``Conditioned.predict``)."""
        parts = [m.predict(t, now, sigma_lw) for m in self.members]
        mean = np.mean([p.mean for p in parts], axis=0)
        second = np.mean([p.std**2 + p.mean**2 for p in parts], axis=0)
        std = np.sqrt(np.maximum(second - mean**2, 0.0))
        return Prediction(parts[0].t, mean, std, parts[0].channels)


@dataclass
class DemoError:
    """One demo's whole-trajectory mean absolute error (user units) per SM channel and over all SM dims."""

    demo: str
    per_channel: dict[str, float]
    overall: float


def check_demos_fit(demos: DemoSet, spec: ModelSpec) -> DemoSet:
    """``demos``, after checking that they hold every channel the model reads, with its dim: one error line
    naming the first that is missing (a file of another task)."""
    have = {c.name: c for c in demos.channels}
    needed = [*spec.sm_channels, *spec.param_channels, *([spec.image_channel] if spec.image_channel else [])]
    for c in needed:
        found = have.get(c.name)
        if found is None or found.dim != c.dim:
            what = "no channel" if found is None else f"channel {c.name!r} of dim {found.dim}, not"
            task = demos.task.get("name", "another task")
            raise CnmpError(
                f"{demos.path}: has {what} {c.name!r} of dim {c.dim} that the model ({spec.task}) reads; "
                f"expected a file of the run's task (this one is {task})"
            )
    return demos


def held_out_errors(
    predictor: Predictor | Ensemble, demos: list[Demo], condition_at: tuple[float, ...] | list[float] = (0.0,)
) -> list[DemoError]:
    """Each of ``demos`` predicted at its own phases, conditioned on every SM channel of its samples at the
    fractions ``condition_at`` (K,) of its length, with its task parameters and its image there; its error
    as training's val_mae measures it (``trainer.val_condition_at``; val_mae pools the samples, so the
    mean over demos equals it for equal-length demos)."""
    spec, channels = predictor.spec, predictor.channels
    errors = []
    for demo in demos:
        conditions = [Observation.at(demo, channels, f) for f in condition_at]
        image = None
        if spec.image_channel is not None:
            image = demo.obs[spec.image_channel.name][demo.index_at(condition_at[0])]
        params = demo.params if spec.param_channels else None
        prediction = predictor.predict(conditions, demo.phase(), params, image)
        gap = np.abs(prediction.mean - demo.sm(channels))  # (N, D)
        per_channel, start = {}, 0
        for c in channels:
            per_channel[c.name] = float(gap[:, start : start + c.dim].mean())
            start += c.dim
        errors.append(DemoError(demo.name, per_channel, float(gap.mean())))
    return errors


def load_predictor(run: str | Path, members: list[str | Path] = ()) -> Predictor | Ensemble:
    """The best model of ``run`` (see ``Predictor.load``), or, with ``members`` (other runs trained on the
    same data), the ensemble of all of them."""
    first = Predictor.load(run)
    return Ensemble([first, *(Predictor.load(m) for m in members)]) if members else first


__all__ = [
    "DemoError",
    "held_out_errors",
    "Observation",
    "Prediction",
    "Predictor",
    "Conditioned",
    "Ensemble",
    "EnsembleConditioned",
    "load_predictor",
    "parse_condition",
    "parse_params",
    "read_conditions",
    "COND_GRAMMAR",
]


@dataclass
class RunPrediction:
    """What ``cnmp predict RUN`` computes: the prediction, its conditions, the demo it was conditioned on
    (``--demo``) and the demo file (None when not read)."""

    predictor: Predictor | Ensemble
    prediction: Prediction
    conditions: list[Observation]
    truth: Demo | None
    demos: DemoSet | None


def predict_run(
    run: str | Path,
    members: list[str | Path] = (),
    cond: list[str] = (),
    cond_file: str | Path | None = None,
    params: str | None = None,
    demo: str | None = None,
    data: str | Path | None = None,
    steps: int = 200,
    sigma_lw: float | None = None,
    need_demos: bool = False,
    on_params=None,
) -> RunPrediction:
    """Predict with ``run`` (and ``members``) conditioned as the command line says: ``cond`` texts
    (``t=0.2,x=0.2``), rows of ``cond_file``, ``params`` (``h_o=3,h_w=3``; ``on_params(spec, gamma)`` sees
    them first), or ``demo``'s start, params and image; the demo file (``data``, default the run's) is read
    for ``demo``, for ``need_demos`` or when ``data`` is given, and checked to fit the model."""
    found = run_folder.find_run(run)
    predictor = load_predictor(found, list(members))
    spec = predictor.spec
    conditions = [parse_condition(c, spec.sm_channels) for c in cond]
    if cond_file:
        conditions += read_conditions(cond_file, spec.sm_channels)
    gamma = parse_params(params, spec.param_channels) if params else None
    if on_params is not None:
        on_params(spec, gamma)
    dataset = Path(data) if data else run_folder.Run(found).dataset
    demos = None
    if (demo or need_demos or data) and dataset.exists():
        demos = check_demos_fit(load_demos(dataset), spec)
    truth = None
    if demo:
        if demos is None:
            raise CnmpError(f"--demo {demo}: dataset {dataset} is missing, give --data FILE")
        truth = demos.demo(demo)
        gamma = truth.params if gamma is None else gamma
        conditions = conditions or [Observation.start_of(truth, spec.sm_channels)]
    image = truth.obs[spec.image_channel.name][0] if truth is not None and spec.image_channel else None
    prediction = predictor.predict(conditions, steps, gamma, image, sigma_lw)
    return RunPrediction(predictor, prediction, conditions, truth, demos)


@dataclass
class SplitErrors:
    """``cnmp predict RUN --split NAME``: each demo of the split predicted from ``fractions`` of it."""

    split: str
    dataset: Path
    fractions: list[float]
    channels: list[str]
    errors: list[DemoError]

    def means(self) -> tuple[dict[str, float], float]:
        """The mean error per channel and over all SM dims."""
        per_channel = {n: float(np.mean([e.per_channel[n] for e in self.errors])) for n in self.channels}
        return per_channel, float(np.mean([e.overall for e in self.errors]))

    def save(self, path: str | Path, force: bool = False) -> Path:
        """A CSV, one row a demo: demo, <channel>_mae..., all_mae."""
        path = Path(path)
        claim(path, ERRORS, force, remove=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["demo", *(f"{n}_mae" for n in self.channels), "all_mae"])
            for e in self.errors:
                writer.writerow([e.demo, *(e.per_channel[n] for n in self.channels), e.overall])
        return path


def split_errors(
    run: str | Path,
    members: list[str | Path] = (),
    data: str | Path | None = None,
    split: str = "valid",
    condition_at: str | None = None,
) -> SplitErrors:
    """Every demo of ``split`` in ``data`` (default the run's file) conditioned at the fractions
    ``condition_at`` ("0,1"; default the run's ``trainer.val_condition_at``) of its length: its error."""
    the_run = run_folder.Run(run)
    if condition_at is None:
        fractions = list(the_run.config.get("trainer", {}).get("val_condition_at", [0.0]))
    else:
        try:
            fractions = [float(f) for f in condition_at.split(",")]
        except ValueError:
            fractions = []
        if not fractions or not all(0.0 <= f <= 1.0 for f in fractions):
            raise CnmpError(f"--condition-at {condition_at}: expected fractions in [0, 1], e.g. 0,1")
    dataset = Path(data) if data else the_run.dataset
    if not dataset.exists():
        raise CnmpError(f"--split {split}: dataset {dataset} is missing, give --data FILE")
    demos = load_demos(dataset)
    if split not in demos.masks:
        have = ", ".join(sorted(demos.masks)) or "none"
        raise CnmpError(f"--split {split}: {dataset} has no such split, expected one of: {have}")
    chosen = demos.split(split)
    if not chosen:
        raise CnmpError(f"--split {split}: {dataset} has no demo in that split")
    predictor = load_predictor(the_run.path, list(members))
    check_demos_fit(demos, predictor.spec)
    names = [c.name for c in predictor.channels]
    return SplitErrors(split, dataset, fractions, names, held_out_errors(predictor, chosen, fractions))
