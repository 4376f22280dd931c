"""What ``cnmp predict RUN`` computes from the command line's conditions (``predict_run``), and each held-out
demo's error (``held_out_errors``, ``split_errors``)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnmp_cli import run as run_folder
from cnmp_cli.data.format import Demo, DemoSet, load_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.spec import ModelSpec
from cnmp_cli.outputs import ERRORS, claim
from cnmp_cli.predict.conditions import Observation, parse_condition, parse_params, read_conditions
from cnmp_cli.predict.predictor import Ensemble, Prediction, Predictor, load_predictor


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
    channels = predictor.channels
    errors = []
    for demo in demos:
        conditions = [Observation.at(demo, channels, f) for f in condition_at]
        prediction = predict_demo(predictor, demo, conditions, condition_at[0])
        gap = np.abs(prediction.mean - demo.sm(channels))  # (N, D)
        per_channel, start = {}, 0
        for c in channels:
            per_channel[c.name] = float(gap[:, start : start + c.dim].mean())
            start += c.dim
        errors.append(DemoError(demo.name, per_channel, float(gap.mean())))
    return errors


def predict_demo(
    predictor: Predictor | Ensemble, demo: Demo, conditions: list[Observation], image_at: float = 0.0
) -> Prediction:
    """``demo`` predicted at its own phases from ``conditions``, with its task parameters and its image at
    the fraction ``image_at`` of its length, where the model reads them."""
    spec = predictor.spec
    image = None
    if spec.image_channel is not None:
        image = demo.obs[spec.image_channel.name][demo.index_at(image_at)]
    params = demo.params if spec.param_channels else None
    return predictor.predict(conditions, demo.phase(), params, image)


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
