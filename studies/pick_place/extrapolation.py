"""How a ur10-pick-place CNMP extrapolates in gamma, away from §7.4's test settings.

The scripted expert is recorded at settings beyond the training range that §7.4 does not test
(``SETTINGS``, written to ``extrapolation.h5`` beside DATA, as validation data: never a test set). For the
runs of each setting of ``cnmp train -m`` sweeps (their ``sweep.csv``, run folders relative to the working
directory; grouped by the overrides less ``trainer.seed``), and for §7.4's linear fit, each conditioned on
the demo's start and gamma: the flange height where the expert's flange crosses the wall, less the
expert's there (cm, median over the seeds; the expert carries the object's bottom 6 cm above the wall),
and the worst joint's mean absolute error (degrees, median over the seeds).

    python -m studies.pick_place.extrapolation DATA.h5 --sweep SWEEP.csv [SWEEP.csv ...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cnmp_cli import record
from cnmp_cli.data.format import load_demos
from cnmp_cli.experiments.metrics import joint_errors_deg
from cnmp_cli.predict import Predictor
from cnmp_cli.sweep_table import run_groups
from studies.pick_place.clearance import crossing_gap
from studies.pick_place.fit import linear_fit, start_predictions

SETTINGS = ((6, 9), (6, 10), (4, 10), (7, 8), (8, 8))  # (h_o, h_w): beyond the training box, not tested


def main(data_path: str, sweeps: list[str]) -> None:
    data = load_demos(data_path)
    out = Path(data_path).with_name("extrapolation.h5")
    settings = [list(s) for s in SETTINGS]
    record("ur10-pick-place", out, 0, 0, task_args={"test_settings": settings}, n_test=len(settings))
    expert = load_demos(out).split("test")
    linear = linear_fit(data)
    names = [f"({d.params[0]:g}, {d.params[1]:g})" for d in expert]
    print("| setting | " + " | ".join(f"{n} cm / °" for n in names) + " |")
    print("| --- |" + " --- |" * len(names))
    rows = {g: [Predictor.load(r) for r in runs] for g, runs in run_groups(sweeps).items()}
    for setting, predictors in rows.items():
        cells = []
        for d in expert:
            cnmp = start_predictions(predictors, d)
            gap = np.median([crossing_gap(m, d.obs["joints"]) for m in cnmp])
            err = np.median([joint_errors_deg(m, d.obs["joints"]).max() for m in cnmp])
            cells.append(f"{gap:+.1f} / {err:.2f}")
        print(f"| `{setting}` ({len(predictors)} seeds) | " + " | ".join(cells) + " |")
    cells = []
    for d in expert:
        line = linear.predict(d.params, d.phase())
        truth = d.obs["joints"]
        cells.append(f"{crossing_gap(line, truth):+.1f} / {joint_errors_deg(line, truth).max():.2f}")
    print("| linear fit | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    if len(sys.argv) < 4 or sys.argv[2] != "--sweep":
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[3:])
