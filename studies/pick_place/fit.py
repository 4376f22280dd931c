"""Where a ur10-pick-place CNMP's joint error comes from: its training demos, or interpolation in gamma.

For every training and validation demo of the recording (never a test demo): each run's worst-joint mean
absolute error (degrees) conditioned, as §7.4 conditions, on the demo's start and gamma; the same for the
per-phase least-squares fit on [1, h_o, h_w] (§7.4's linear fit); the error of the runs' mean prediction
(the mean of their mu: what an ensemble of the runs would predict); and, for the validation demos, the worst
joint's error in each tenth of the phase, median over the runs, beside the linear fit's.

    python -m studies.pick_place.fit DATA.h5 RUN_DIR [RUN_DIR ...]

With ``--sweep``, for the runs of ``cnmp train -m`` sweeps (their ``sweep.csv``, run folders relative to
the working directory) grouped by setting (the overrides less ``trainer.seed``): the validation demos'
worst-joint error, median over the setting's seeds, and that of the seeds' mean prediction:

    python -m studies.pick_place.fit DATA.h5 --sweep SWEEP.csv [SWEEP.csv ...]
"""

from __future__ import annotations

import sys

import numpy as np

from cnmp_cli.baselines import LinearFitBaseline
from cnmp_cli.data.format import load_demos
from cnmp_cli.experiments.metrics import joint_errors_deg
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.sweep_table import run_groups

N_JOINTS = 6


def by_tenth(predicted: np.ndarray, truth: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """The largest joint's absolute error (degrees) averaged in each tenth of the phase, (10,)."""
    err = np.degrees(np.abs(predicted - truth)).max(axis=1)
    tenth = np.minimum((phase * 10).astype(int), 9)
    return np.array([err[tenth == k].mean() for k in range(10)])


def linear_fit(data) -> LinearFitBaseline:
    """§7.4's per-phase least-squares fit on [1, gamma] to the training demos' joints."""
    train = data.split("train")
    return LinearFitBaseline(
        [d.phase() for d in train],
        [d.sm(data.sm_channels)[:, :N_JOINTS] for d in train],
        np.stack([d.params for d in train]),
    )


def start_predictions(predictors, d) -> list[np.ndarray]:
    """Each predictor's joints (N, 6) for demo ``d``, conditioned on its start and gamma."""
    gamma = np.asarray(d.params, dtype=np.float32)
    start = Observation(0.0, {c.name: d.obs[c.name][0] for c in predictors[0].spec.sm_channels})
    return [p.predict([start], d.phase(), params=gamma).channel("joints")[0] for p in predictors]


def by_setting(data_path: str, sweeps: list[str]) -> None:
    data = load_demos(data_path)
    groups = run_groups(sweeps)
    linear = linear_fit(data)
    print(
        "| setting | valid demo | median worst joint over seeds | the seeds' mean prediction | linear fit |"
    )
    print("| --- | --- | --- | --- | --- |")
    for setting, runs in groups.items():
        predictors = [Predictor.load(r) for r in runs]
        for d in data.split("valid"):
            cnmp = start_predictions(predictors, d)
            single = np.median([joint_errors_deg(m, d.obs["joints"]).max() for m in cnmp])
            mean = joint_errors_deg(np.mean(cnmp, axis=0), d.obs["joints"]).max()
            line = joint_errors_deg(linear.predict(d.params, d.phase()), d.obs["joints"]).max()
            where = f"({d.params[0]:g}, {d.params[1]:g})"
            print(
                f"| `{setting}` ({len(runs)} seeds) | {where} | {single:.3f}° | {mean:.3f}° | {line:.3f}° |"
            )


def main(data_path: str, runs: list[str]) -> None:
    data = load_demos(data_path)
    predictors = [Predictor.load(r) for r in runs]
    linear = linear_fit(data)
    print("split  (h_o, h_w)  CNMP worst joint per run (deg)  |  the runs' mean mu  |  linear fit")
    for split in ("train", "valid"):
        for d in data.split(split):
            gamma = np.asarray(d.params, dtype=np.float32)
            phase, truth = d.phase(), d.obs["joints"]
            cnmp = start_predictions(predictors, d)
            line = linear.predict(gamma, phase)
            errors = " ".join(f"{joint_errors_deg(m, truth).max():.3f}" for m in cnmp)
            mean_error = joint_errors_deg(np.mean(cnmp, axis=0), truth).max()
            line_error = joint_errors_deg(line, truth).max()
            where = f"{split:5s}  ({gamma[0]:g}, {gamma[1]:g})"
            print(f"{where}  {errors}  |  {mean_error:.3f}  |  {line_error:.3f}")
            if split == "valid":
                tenths = np.median([by_tenth(m, truth, phase) for m in cnmp], axis=0)
                print("   by tenth of the phase, CNMP median:", " ".join(f"{e:.2f}" for e in tenths))
                print(
                    "   by tenth of the phase, linear fit: ",
                    " ".join(f"{e:.2f}" for e in by_tenth(line, truth, phase)),
                )


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    if sys.argv[2] == "--sweep":
        by_setting(sys.argv[1], sys.argv[3:])
    else:
        main(sys.argv[1], sys.argv[2:])
