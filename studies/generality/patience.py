"""What ``trainer.patience=P`` would have done to the runs of ``cnmp bench generality``: read from each
run's metrics.csv (the rule stops a run exactly where its own validations say, tests/test_train.py), the
step it would stop at, the training time there, and the best val_mae by then against the full run's best.

    python -m studies.generality.patience OUT/generality/runs [--patience 4 10]
"""

from __future__ import annotations

import argparse
import csv
import statistics
from pathlib import Path

from cnmp_cli import run as run_folder
from cnmp_cli.train.loop import patience_over_at


def stop_of(rows: list[tuple[int, float, float]], patience: int, every: int) -> tuple[int, float, float]:
    """(step, best val_mae by then, elapsed s there) where ``patience`` validations without a new best end
    a run whose validations are ``rows`` of (step, val_mae, elapsed_s); its last row where none do."""
    best, best_step = float("inf"), 0
    for step, val, elapsed in rows:
        if val < best:
            best, best_step = val, step
        if patience_over_at(step, best_step, patience, every):
            return step, best, elapsed
    return rows[-1][0], best, rows[-1][2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, help="the runs folder of a generality run")
    parser.add_argument("--patience", type=int, nargs="+", default=[4, 10])
    args = parser.parse_args()
    metrics = sorted(args.runs.glob("*/seed-*/runs/*/*/metrics.csv"))
    for patience in args.patience:
        ratios, times, full = [], [], []
        for path in metrics:
            every = int(run_folder.Run(path.parent).config["trainer"]["val_every"])
            rows = [
                (int(r["step"]), float(r["val_mae"]), float(r["elapsed_s"]))
                for r in csv.DictReader(path.open())
            ]
            step, best, elapsed = stop_of(rows, patience, every)
            ratios.append(best / min(v for _, v, _ in rows))
            times.append(elapsed)
            full.append(rows[-1][2])
        median, worse = statistics.median, sum(r > 1 for r in ratios)
        print(
            f"patience {patience}: {len(metrics)} runs; median training time {median(times):.0f} s against "
            f"{median(full):.0f} s for all steps; best val_mae by the stop / the full run's: median "
            f"{median(ratios):.3f}, largest {max(ratios):.3f}, above 1 in {worse}/{len(ratios)}"
        )


if __name__ == "__main__":
    main()
