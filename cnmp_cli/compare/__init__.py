"""``cnmp compare RUN_OR_FILE``: does the CNMP earn its place on the user's own demos? The CNMP (a run, or
one trained here on the file with the packaged defaults) and every baseline a user would try, each sized by
leave-one-out over the training demos (``cnmp_cli.compare.sizing``), predict each demo of a split from the
same observations; the comparison is their errors per demo, with intervals, wins and ratios.

The error of a prediction is its mean absolute error over the demo's own phases and every SM dim, in the
data's units (as ``cnmp predict --split`` reports it).
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnmp_cli import run as run_folder
from cnmp_cli.baselines import Condition
from cnmp_cli.compare.sizing import FAMILIES, Demos, Sized, setting_text, size
from cnmp_cli.data.format import Channel, Demo, load_demos, require_file
from cnmp_cli.errors import CnmpError
from cnmp_cli.outputs import COMPARISON
from cnmp_cli.predict import Observation, Predictor, load_predictor
from cnmp_cli.predict.evaluation import check_demos_fit, predict_demo

COMPARISON_FILE = "comparison.json"
CONDITIONINGS = "start, start+end, start+mid or random:N (N random points per demo)"
FIXED = {"start": (0.0,), "start+end": (0.0, 1.0), "start+mid": (0.0, 0.5)}
CNMP = "CNMP"
BEST_BASELINE = "best baseline in each case"
EVAL_STREAM, LOO_STREAM = 0, 1  # the random points of the compared demos and of the held-out training demos


@dataclass(frozen=True)
class Conditioning:
    """Where each demo is observed: fixed ``fractions`` of its length, or ``points`` random ones (drawn per
    demo from the comparison's seed, the same for every model)."""

    text: str
    fractions: tuple[float, ...] | None
    points: int = 0

    @classmethod
    def parse(cls, text: str) -> Conditioning:
        """``start`` | ``start+end`` | ``start+mid`` | ``random:N``; anything else is one error."""
        if text in FIXED:
            return cls(text, FIXED[text])
        match = re.fullmatch(r"random:(\d+)", text)
        if match is None or not 1 <= int(match.group(1)) <= 100:
            raise CnmpError(f"--cond {text}: expected {CONDITIONINGS} with 1 <= N <= 100")
        return cls(text, None, int(match.group(1)))

    def at(self, seed: int, stream: int, index: int) -> list[float]:
        """The fractions of demo ``index`` of ``stream`` to observe."""
        if self.fractions is not None:
            return list(self.fractions)
        return sorted(np.random.default_rng([seed, stream, index]).uniform(0.0, 1.0, self.points).tolist())


@dataclass
class ModelSummary:
    """One model's errors over the compared demos and how the CNMP stands against it."""

    name: str
    setting: str
    loo_error: float | None
    mean: float
    half_width: float | None
    cnmp_wins: int
    ratio: float  # geometric mean of the CNMP's error / this model's, over the demos
    ratio_interval: tuple[float, float] | None


@dataclass
class Comparison:
    """What ``cnmp compare`` found: per demo of ``split``, each model's error (``errors[model]`` (n,))."""

    run: Path
    dataset: Path
    split: str
    conditioning: str
    seed: int
    demos: list[str]
    errors: dict[str, np.ndarray]
    sized: dict[str, Sized]
    skipped: dict[str, str]
    train: list[Demo]
    channels: list[Channel]
    shown: list[tuple[Demo, list[Observation], dict[str, np.ndarray]]]  # the first demos' predictions

    def summaries(self) -> list[ModelSummary]:
        """Every model, the CNMP first, then the pseudo-model that is the best baseline in each case."""
        rows = []
        for name, errors in self.all_errors().items():
            sized = self.sized.get(name)
            loo = None if sized is None or sized.loo_errors is None else min(sized.loo_errors)
            mean, half = _t_interval(errors)
            log_ratio = np.log(np.maximum(self.errors[CNMP], 1e-12) / np.maximum(errors, 1e-12))
            centre, spread = _t_interval(log_ratio)
            interval = None if spread is None else (math.exp(centre - spread), math.exp(centre + spread))
            wins = int(np.sum(self.errors[CNMP] < errors))
            setting = "" if sized is None else setting_text(sized.setting)
            rows.append(ModelSummary(name, setting, loo, mean, half, wins, math.exp(centre), interval))
        return rows

    def all_errors(self) -> dict[str, np.ndarray]:
        """``errors`` and, with two baselines or more, the best baseline's error in each case."""
        baselines = [e for name, e in self.errors.items() if name != CNMP]
        if len(baselines) < 2:
            return dict(self.errors)
        return {**self.errors, BEST_BASELINE: np.min(baselines, axis=0)}

    def best(self) -> str:
        """The model of the lowest mean error."""
        return min(self.errors, key=lambda name: float(np.mean(self.errors[name])))

    def save(self, out: Path) -> list[Path]:
        """``comparison.json`` (every figure, the chosen sizes and their leave-one-out errors) and
        ``errors.csv`` (a row per demo, a column per model) in ``out``."""
        out.mkdir(parents=True, exist_ok=True)
        table = out / "errors.csv"
        with table.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["demo", *self.errors])
            for i, demo in enumerate(self.demos):
                writer.writerow([demo, *(float(e[i]) for e in self.errors.values())])
        baselines = {
            name: {
                "setting": s.setting,
                "tried": [
                    {"setting": t, "loo_error": e if e is not None and math.isfinite(e) else None}
                    for t, e in zip(s.tried, s.loo_errors or [None] * len(s.tried), strict=True)
                ],
            }
            for name, s in self.sized.items()
        }
        summary = {
            "format": COMPARISON,
            "complete": True,
            "run": str(self.run),
            "dataset": str(self.dataset),
            "split": self.split,
            "conditioning": self.conditioning,
            "seed": self.seed,
            "train_demos": len(self.train),
            "demos": self.demos,
            "best": self.best(),
            "models": [s.__dict__ for s in self.summaries()],
            "baselines": baselines,
            "skipped": self.skipped,
        }
        path = out / COMPARISON_FILE
        path.write_text(json.dumps(summary, indent=1))
        return [path, table]


def _t_interval(values: np.ndarray) -> tuple[float, float | None]:
    from cnmp_cli.experiments.stats import t_interval

    return t_interval([float(v) for v in values])


def baseline_view(demos: list[Demo], channels: list[Channel], with_params: bool) -> Demos:
    """``demos`` as the baselines see them."""
    params = np.stack([np.asarray(d.params, dtype=float) for d in demos]) if with_params else None
    return Demos([d.phase() for d in demos], [d.sm(channels).astype(float) for d in demos], params)


def as_baseline_conditions(observations: list[Observation], channels: list[Channel]) -> list[Condition]:
    """Observations of every SM channel as the baselines' ``(t, values (D,), mask (D,))``."""
    conditions = []
    for o in observations:
        values = np.concatenate([np.asarray(o.values[c.name], dtype=float).ravel() for c in channels])
        conditions.append((o.t, values, np.ones_like(values)))
    return conditions


def split_demos(demos, split: str, seed: int, run_dir: Path | None) -> tuple[list[Demo], list[Demo]]:
    """The training demos of a run (trained with ``seed``, in ``run_dir``; None: before training) and the
    demos of ``split`` (valid: those it validates on; test: ``/mask/test``); a split without demos is one
    error."""
    from cnmp_cli.train.splits import train_valid_demos

    train, valid = train_valid_demos(demos, seed, run_dir, log=lambda message: None)
    names = {d.name for d in train}
    if split == "valid":
        chosen = [d for d in valid if d.name not in names]
        hint = "import it with --valid-fraction above 0"
    elif split == "test":
        chosen = demos.split("test") if "test" in demos.masks else []  # (no mask: split gives every demo)
        hint = "import it with --test-fraction above 0 (cnmp import) or record it with --n-test"
    else:
        raise CnmpError(f"--split {split}: expected valid or test")
    if not chosen:
        raise CnmpError(
            f"--split {split}: {demos.path} has no {split} demos apart from the training ones; {hint}"
        )
    if len(train) < 2:
        raise CnmpError(f"{demos.path}: {len(train)} training demo, expected at least 2 to fit the baselines")
    return train, chosen


def default_split(demos) -> str:
    """``test`` where the file has test demos, else ``valid``."""
    return "test" if demos.masks.get("test") else "valid"


VALID_NOTE = (
    "note: the valid demos also chose the CNMP's best checkpoint (trainer.val_condition_at), so its valid "
    "figures lean its way; a file with /mask/test is compared on its test demos"
)
RESERVED = ("data", "task.dataset", "run_dir", "trainer.resume")  # what compare decides itself


def file_config(file: Path, out: Path, overrides: list[str]):
    """The composed config (Config, plain dict) that ``train_on_file`` trains with."""
    from cnmp_cli.config import compose_config

    return compose_config([f"data={file}", f"run_dir={out / 'runs'}", *overrides])


def train_on_file(file: Path, out: Path, overrides: list[str], log) -> Path:
    """A CNMP trained on ``file`` with the packaged defaults (``data=FILE``) plus ``overrides``, its run
    under ``out/runs``: the run folder."""
    from cnmp_cli.train import train

    cfg, raw = file_config(file, out, overrides)
    log(f"training a CNMP on {file} with the packaged defaults and {overrides or 'no overrides'}")
    result = train(cfg, raw, overrides, log=log)
    best = f"val_mae {result.best_val_mae:.4g} at step {result.best_step}"
    log(f"trained the CNMP: {best}, {result.wall_s:.0f} s")
    return Path(result.run_dir)


def compare(
    source: str | Path,
    cond: str = "start",
    split: str | None = None,
    out: str | Path = "comparison",
    overrides: list[str] = (),
    seed: int = 0,
    log=print,
) -> Comparison:
    """Compare the CNMP of ``source`` (a run folder, or a demo file to train one on in ``out/runs``) with
    every baseline on the demos of ``split`` (None: ``default_split``), each observed as ``cond`` says
    (``seed``: random points)."""
    conditioning = Conditioning.parse(cond)
    out = Path(out)
    path = Path(source)
    if path.is_dir():
        if overrides:
            raise CnmpError(
                f"{source}: a run is compared as it was trained, expected no overrides ({overrides[0]})"
            )
        run_path = run_folder.find_run(path)
    else:
        given = next((o for o in overrides if o.split("=")[0].lstrip("+~") in RESERVED), None)
        if given is not None:
            raise CnmpError(
                f"{given}: compare trains on {source} into {out / 'runs'}, expected no such override"
            )
        file_demos = load_demos(require_file(path))
        split = split or default_split(file_demos)
        split_demos(file_demos, split, 0, None)  # bad files and splits before training
        from cnmp_cli.config import compose_config

        compose_config([f"data={path}", *overrides])  # bad overrides too
        _mark_started(out)
        run_path = train_on_file(path, out, list(overrides), log)
    run = run_folder.Run(run_path)
    predictor = load_predictor(run.path)
    demos = check_demos_fit(load_demos(run.dataset), predictor.spec)
    split = split or default_split(demos)
    if split == "valid":
        log(VALID_NOTE)
    seed_trained = int(run.config.get("trainer", {}).get("seed", 0))
    train, chosen = split_demos(demos, split, seed_trained, run.path)
    sized, skipped = size_baselines(train, predictor, conditioning, seed, log)
    errors, shown = evaluate(predictor, sized, chosen, conditioning, seed)
    names = [d.name for d in chosen]
    channels = predictor.channels
    return Comparison(
        run.path,
        run.dataset,
        split,
        conditioning.text,
        seed,
        names,
        errors,
        sized,
        skipped,
        train,
        channels,
        shown,
    )


def size_baselines(
    train: list[Demo],
    predictor: Predictor,
    conditioning: Conditioning,
    seed: int = 0,
    log=print,
    tries: int | None = None,
) -> tuple[dict[str, Sized], dict[str, str]]:
    """Every baseline that admits ``conditioning`` and the model's inputs, sized by leave-one-out over
    ``train`` (``tries``: among its first so many settings); and why the others are left out."""
    channels, with_params = predictor.channels, bool(predictor.spec.param_channels)
    view = baseline_view(train, channels, with_params)

    def loo_condition(i: int) -> tuple[list[Condition], np.ndarray]:
        observations = [Observation.at(train[i], channels, f) for f in conditioning.at(seed, LOO_STREAM, i)]
        return as_baseline_conditions(observations, channels), train[i].phase()

    sized, skipped = {}, {}
    for family in FAMILIES:
        if not family.admits(conditioning.fractions, with_params):
            skipped[family.name] = (
                "needs the start observed" if family.needs_start else "needs task parameters"
            )
            continue
        log(f"sizing {family.name} by leave-one-out over {len(train)} training demos")
        sized[family.name] = size(family, view, loo_condition, seed, tries)
    return sized, skipped


def evaluate(
    predictor: Predictor,
    sized: dict[str, Sized],
    demos: list[Demo],
    conditioning: Conditioning,
    seed: int = 0,
) -> tuple[dict[str, np.ndarray], list]:
    """The error (n,) of the CNMP and of each sized baseline on each of ``demos``, all observed at the same
    points; and the first three demos' predictions (for the overlay)."""
    channels, with_params = predictor.channels, bool(predictor.spec.param_channels)
    errors: dict[str, list[float]] = {CNMP: [], **{name: [] for name in sized}}
    shown = []
    for i, demo in enumerate(demos):
        observations = [Observation.at(demo, channels, f) for f in conditioning.at(seed, EVAL_STREAM, i)]
        truth, t = demo.sm(channels).astype(float), demo.phase()
        means = {CNMP: predict_demo(predictor, demo, observations).mean}
        conditions = as_baseline_conditions(observations, channels)
        params = np.asarray(demo.params, dtype=float) if with_params else None
        for name, s in sized.items():
            means[name] = s.predict(conditions, t, params)
        for name, mean in means.items():
            errors[name].append(float(np.abs(mean - truth).mean()))
        if i < 3:
            shown.append((demo, observations, means))
    return {name: np.asarray(e) for name, e in errors.items()}, shown


def _mark_started(out: Path) -> None:
    """Claim ``out`` as a comparison folder before training into it (a rerun may then replace it)."""
    out.mkdir(parents=True, exist_ok=True)
    marker = out / COMPARISON_FILE
    if not marker.exists():
        marker.write_text(json.dumps({"format": COMPARISON, "complete": False}))
