"""Closed-loop success of a trained ur10-containers run, without and with a mid-carry mass change (§7.5).

    .venv/bin/python scripts/evaluate_containers.py [RUN] [--seeds 20]

Without: each seed draws a container (cube or cylinder, light or heavy, a mass within its category's range).
With: each seed draws a light container and, at a random phase in [0.3, 0.7], adds the mass that makes it
heavy (the thesis's marbles); success then means placing it at the heavy-category target.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.table import Table

from cnmp_cli.errors import CnmpError
from cnmp_cli.execute import execute
from cnmp_cli.reproduce import containers_scene


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", nargs="?", default="runs/ur10-containers")
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    table = Table(title=f"ur10-containers closed loop, {args.run}")
    for col in ("seed", "mass change", "container", "perturbation", "success", "error", "halt", "failure"):
        table.add_column(col)
    wins = {False: 0, True: 0}
    rates = []
    for mass_change in (False, True):
        for seed in range(args.seeds):
            args_, perturbations = containers_scene(seed, mass_change)
            try:
                o = execute(
                    args.run, "ur10-containers", perturbations=perturbations, seed=seed, scene=args_
                ).outcome
            except CnmpError as exc:
                o = {**exc.rollout.outcome, "failure": str(exc)}
            wins[mass_change] += o["success"]
            rates.append(o["control_rate_hz"])
            table.add_row(
                str(seed),
                str(mass_change),
                f"{args_['shape']} {args_['mass']:.2f} kg",
                ", ".join(map(str, perturbations)),
                str(o["success"]),
                f"{o['placement_error_m'] * 100:.1f} cm",
                f"{o['halt_time_s']:.1f} s",
                o["failure"][:60],
            )
    Console(width=160).print(table)
    print(
        f"success: {wins[False]}/{args.seeds} without a mass change, {wins[True]}/{args.seeds} with one; "
        f"control ticks/s median {np.median(rates):.0f} (min {min(rates):.0f}, max {max(rates):.0f})"
    )


if __name__ == "__main__":
    main()
