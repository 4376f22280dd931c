"""Measure a trained obstacle2d run as the thesis's §7.1 does.

    .venv/bin/python scripts/evaluate_obstacle2d.py [RUN] [--data datasets/obstacle2d.h5]

Prints, for every demo, the mean absolute error of the predicted mean against the demo when conditioned on
its start point, and for the thesis's conditions (t=0.2, x=0.2, y=-0.37) and (t=1, x=1, y=0.13) whether the
predicted mean avoids the obstacle (clearance > 0) and on which side it passes.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.table import Table

from cnmp_cli import Observation, Predictor, load_demos
from cnmp_cli.data.tasks import Obstacle2D
from cnmp_cli.predict import parse_condition


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", nargs="?", default="runs/obstacle2d")
    parser.add_argument("--data", default="datasets/obstacle2d.h5")
    args = parser.parse_args()
    predictor = Predictor.load(args.run)
    demos = load_demos(args.data)
    split_of = {n: k for k, names in demos.masks.items() for n in names}
    table = Table(title=f"{predictor.run_dir}: conditioned on each demo's start point")
    for col in ("demo", "mask", "y0", "MAE x", "MAE y", "MAE (both)"):
        table.add_column(col)
    maes = {"train": [], "valid": []}
    for d in demos.demos:
        start = Observation(0.0, {c.name: d.obs[c.name][0] for c in predictor.channels})
        pred = predictor.predict([start], d.phase())
        err = np.abs(pred.mean - d.sm(predictor.channels)).mean(axis=0)
        maes.setdefault(split_of.get(d.name, "train"), []).append(err.mean())
        table.add_row(
            d.name,
            split_of.get(d.name, ""),
            f"{d.obs['y'][0, 0]:+.3f}",
            f"{err[0]:.4f}",
            f"{err[1]:.4f}",
            f"{err.mean():.4f}",
        )
    Console().print(table)
    for split, values in maes.items():
        if values:
            print(f"mean MAE over {split} demos: {np.mean(values):.4f}")
    for text in ("t=0.2,x=0.2,y=-0.37", "t=1,x=1,y=0.13"):
        pred = predictor.predict([parse_condition(text, predictor.channels)], 300)
        xy = np.column_stack([pred.channel("x")[0], pred.channel("y")[0]])
        clearance = Obstacle2D.clearance(xy)
        side = "above" if np.interp(0.5, pred.t, xy[:, 1]) > 0 else "below"
        verdict = "avoids the obstacle" if clearance > 0 else "HITS the obstacle"
        print(f"condition {text}: mean {verdict} (clearance {clearance:+.3f}), passes {side}")


if __name__ == "__main__":
    main()
