"""How often a §7.1 (obstacle2d) CNMP avoids the obstacle at conditions off the demonstrations.

For the runs of each setting of ``cnmp train -m`` sweeps (their ``sweep.csv``, run folders relative to the
working directory; grouped by the overrides less ``trainer.seed``): conditioned on one point drawn as §7.1
draws its random conditions, but from another seed (``VALIDATION_SEED``: never §7.1's test draw), the
number of the 100 predicted means that avoid the obstacle, of them those between the modes, the median
distance of the mean from the condition at its t (how closely it passes through it), how many of the
report's evenly spaced conditions across the gap between the modes at t = 0 and at t = 1 collide (the
band where the mean goes from one mode to the other), and the best val_mae; each the median over the
setting's seeds, with every seed's value.

    python scripts/obstacle2d_conditions.py DATA.h5 --sweep SWEEP.csv [SWEEP.csv ...]
"""

from __future__ import annotations

import csv
import sys

import numpy as np
from pick_place_fit import sweep_groups  # beside this script

from cnmp_cli.data.format import load_demos
from cnmp_cli.experiments.metrics import avoids_obstacle
from cnmp_cli.experiments.obstacle2d import between_modes, gap_scan, random_conditions
from cnmp_cli.predict import Observation
from cnmp_cli.run import Run

VALIDATION_SEED = 1000
N_CONDITIONS = 100


def seed_figures(run_dir: str, conditions, gap, t, scan) -> tuple[int, int, float, int]:
    """(avoided, avoided between the modes, median distance from the condition, colliding of ``scan``)
    of one run."""
    predictor = Run(run_dir).best()
    colliding = sum(not avoids_obstacle(predictor.predict([o], t).mean) for o in scan)
    avoided = avoided_gap = 0
    misses = []
    for (tc, xy), between in zip(conditions, gap, strict=True):
        mean = predictor.predict([Observation(tc, {"x": xy[:1], "y": xy[1:]})], t).mean
        ok = avoids_obstacle(mean)
        avoided += ok
        avoided_gap += ok and between
        misses.append(abs(np.interp(tc, t, mean[:, 1]) - xy[1]))
    return avoided, avoided_gap, float(np.median(misses)), colliding


def main(data_path: str, sweeps: list[str]) -> None:
    demos = load_demos(data_path)
    train = demos.split("train")
    t = np.linspace(0.0, 1.0, 300)
    paths = [
        np.stack([np.interp(t, d.phase(), d.sm(demos.sm_channels)[:, k]) for k in range(2)], 1) for d in train
    ]
    sides = [d.scene.get("side") for d in train]
    conditions, _ = random_conditions(paths, t, N_CONDITIONS, VALIDATION_SEED)
    gap = [between_modes(tc, xy[1], paths, sides, t) for tc, xy in conditions]
    scan = []  # the report's scan across the gap between the modes at t = 0 and at t = 1
    for tc in (0.0, 1.0):
        if (found := gap_scan(tc, paths, sides, t)) is not None:  # None: one mode only there
            _, _, x, ys = found
            scan += [Observation(tc, {"x": np.array([x]), "y": np.array([y])}) for y in ys]
    val_mae = {}
    for path in sweeps:
        with open(path, newline="") as fh:
            val_mae |= {row["run_dir"]: float(row["best_val_mae"]) for row in csv.DictReader(fh)}
    print(
        f"{N_CONDITIONS} conditions drawn with seed {VALIDATION_SEED}, {sum(gap)} of them between the modes"
    )
    print(
        "| setting | avoided | between the modes | distance from the condition "
        f"| colliding across the gap, of {len(scan)} | best val_mae |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for setting, runs in sweep_groups(sweeps).items():
        figures = np.array([seed_figures(r, conditions, gap, t, scan) for r in runs])
        maes = [val_mae[r] for r in runs]

        cells = [
            cell(figures[:, 0], "{:.0f}"),
            cell(figures[:, 1], "{:.0f}") + f" of {sum(gap)}",
            cell(figures[:, 2], "{:.3f}"),
            cell(figures[:, 3], "{:.0f}"),
            cell(maes, "{:.4f}"),
        ]
        print(f"| `{setting}` ({len(runs)} seeds) | " + " | ".join(cells) + " |")


def cell(values, fmt: str) -> str:
    """The median of ``values`` and each of them, e.g. ``77 (77, 83, 86)``."""
    return fmt.format(np.median(values)) + " (" + ", ".join(fmt.format(v) for v in values) + ")"


if __name__ == "__main__":
    if len(sys.argv) < 4 or sys.argv[2] != "--sweep":
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[3:])
