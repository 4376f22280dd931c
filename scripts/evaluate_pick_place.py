"""Closed-loop success of a trained ur10-pick-place run at the thesis's settings (§7.4).

    .venv/bin/python scripts/evaluate_pick_place.py [RUN]

Runs ``cnmp execute`` (library form) at the 8 training settings and at the novel ones, and prints success,
placement error, halt time and the control rate of each.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.table import Table

from cnmp_cli.execute import execute

TRAIN = [(o, w) for o in (2, 6) for w in (2, 4, 6, 8)]
NOVEL = [(3, 3), (3, 6), (4, 7), (7, 9), (8, 10), (9, 11)]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", nargs="?", default="runs/ur10-pick-place")
    args = parser.parse_args()
    table = Table(title=f"ur10-pick-place closed loop, {args.run}")
    for col in ("(h_o, h_w)", "kind", "success", "placement error", "halt", "ticks/s", "failure"):
        table.add_column(col)
    wins = {"training": 0, "novel": 0}
    rates = []
    for setting in TRAIN + NOVEL:
        kind = "training" if setting in TRAIN else "novel"
        o = execute(args.run, "ur10-pick-place", params=np.array(setting, dtype=np.float32)).outcome
        wins[kind] += o["success"]
        rates.append(o["control_rate_hz"])
        table.add_row(
            str(setting),
            kind,
            str(o["success"]),
            f"{o['placement_error_m'] * 100:.1f} cm",
            f"{o['halt_time_s']:.2f} s",
            f"{o['control_rate_hz']:.0f}",
            o["failure"],
        )
    Console().print(table)
    print(
        f"success: {wins['training']}/{len(TRAIN)} training settings, {wins['novel']}/{len(NOVEL)} novel; "
        f"control ticks/s median {np.median(rates):.0f} (min {min(rates):.0f}, max {max(rates):.0f})"
    )


if __name__ == "__main__":
    main()
