"""How often a §7.1 (obstacle2d) CNMP avoids the obstacle at conditions off the demonstrations.

For the runs of each setting of ``cnmp train -m`` sweeps (their ``sweep.csv``, run folders relative to the
working directory; grouped by the overrides less ``trainer.seed``): conditioned on one point drawn as §7.1
draws its random conditions, but from another seed (``VALIDATION_SEED``: never §7.1's test draw), the number
of the 100 (``--conditions``) predicted means that avoid the obstacle, of them those between the modes, the
median distance of the mean from the condition at its t (how closely it passes through it), how many of the
report's evenly spaced conditions across the gap between the modes at t = 0 and at t = 1 collide (the band
where the mean goes from one mode to the other), and the best val_mae; each the median over the setting's
seeds, with every seed's value.

    python -m studies.obstacle2d.conditions DATA.h5 [--conditions N] [--misses] --sweep SWEEP.csv [...]

``--conditions N`` draws N conditions (default 100) from the same stream: the first 100 are the default's.
``--misses`` lists, per run, every condition whose mean collides: its t, y, whether it lies between the
modes, and its clearance from the obstacle's edge. ``--last`` evaluates each run's final weights (its last
checkpoint, what a run with ``trainer.val_every=${trainer.steps}`` keeps as its model) instead of its best
val_mae's, and shows their val_mae (the last validation's).
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

from cnmp_cli.data.format import load_demos
from cnmp_cli.experiments.metrics import avoids_obstacle
from cnmp_cli.experiments.obstacle2d import VALIDATION_SEED, between_modes, gap_scan, random_conditions
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.run import LAST, Run, find_run
from cnmp_cli.sweep_table import run_groups
from cnmp_cli.tasks.synthetic import Obstacle2D

N_CONDITIONS = 100


def seed_figures(
    run_dir: str, conditions, gap, t, scan, last: bool = False
) -> tuple[tuple[int, int, float, int], list[str]]:
    """(avoided, avoided between the modes, median distance from the condition, colliding of ``scan``)
    of one run (its final weights with ``last``), and a line for each condition whose mean collides."""
    predictor = Predictor.from_checkpoint(find_run(run_dir) / LAST) if last else Predictor.load(run_dir)
    colliding = sum(not avoids_obstacle(predictor.predict([o], t).mean) for o in scan)
    avoided = avoided_gap = 0
    misses, collided = [], []
    for (tc, xy), between in zip(conditions, gap, strict=True):
        mean = predictor.predict([Observation(tc, {"x": xy[:1], "y": xy[1:]})], t).mean
        ok = avoids_obstacle(mean)
        avoided += ok
        avoided_gap += ok and between
        misses.append(abs(np.interp(tc, t, mean[:, 1]) - xy[1]))
        if not ok:
            where = "between the modes" if between else "among the demos"
            clearance = Obstacle2D.clearance(xy[None])
            collided.append(f"t {tc:.2f}, y {xy[1]:.3f}, {where}, clearance {clearance:.3f}")
    return (avoided, avoided_gap, float(np.median(misses)), colliding), collided


def main(
    data_path: str,
    sweeps: list[str],
    n_conditions: int = N_CONDITIONS,
    list_misses: bool = False,
    last: bool = False,
) -> None:
    demos = load_demos(data_path)
    train = demos.split("train")
    t = np.linspace(0.0, 1.0, 300)
    paths = [
        np.stack([np.interp(t, d.phase(), d.sm(demos.sm_channels)[:, k]) for k in range(2)], 1) for d in train
    ]
    sides = [d.scene.get("side") for d in train]
    conditions, _ = random_conditions(paths, t, n_conditions, VALIDATION_SEED)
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
    if last:  # the final weights' own error: the run's last validation
        val_mae = {run: Run(run).metrics()[-1]["val_mae"] for run in val_mae}
    print(
        f"{n_conditions} conditions drawn with seed {VALIDATION_SEED}, {sum(gap)} of them between the modes"
    )
    print(
        "| setting | avoided | between the modes | distance from the condition "
        f"| colliding across the gap, of {len(scan)} | {'final' if last else 'best'} val_mae |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    listed = []
    for setting, runs in run_groups(sweeps).items():
        results = [seed_figures(r, conditions, gap, t, scan, last) for r in runs]
        figures = np.array([seed for seed, _ in results])
        listed += [(r, collided) for r, (_, collided) in zip(runs, results, strict=True)]
        maes = [val_mae[r] for r in runs]

        cells = [
            cell(figures[:, 0], "{:.0f}"),
            cell(figures[:, 1], "{:.0f}") + f" of {sum(gap)}",
            cell(figures[:, 2], "{:.3f}"),
            cell(figures[:, 3], "{:.0f}"),
            cell(maes, "{:.4f}"),
        ]
        print(f"| `{setting}` ({len(runs)} seeds) | " + " | ".join(cells) + " |")
    for run, collided in listed if list_misses else []:
        print(f"\n{run}: {len(collided)} of {n_conditions} collide")
        for line in collided:
            print(f"- {line}")


def cell(values, fmt: str) -> str:
    """The median of ``values`` and each of them, e.g. ``77 (77, 83, 86)``."""
    return fmt.format(np.median(values)) + " (" + ", ".join(fmt.format(v) for v in values) + ")"


def positive(text: str) -> int:
    """``--conditions``: a whole number >= 1."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of conditions >= 1")
    return int(text)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("data", help="the §7.1 recording the sweeps trained on")
    parser.add_argument("--conditions", type=positive, default=N_CONDITIONS)
    parser.add_argument("--misses", action="store_true", help="list every condition whose mean collides")
    parser.add_argument("--sweep", nargs="+", required=True, help="sweep.csv files of cnmp train -m")
    parser.add_argument("--last", action="store_true", help="evaluate each run's final weights")
    args = parser.parse_args()
    main(args.data, args.sweep, args.conditions, args.misses, args.last)
