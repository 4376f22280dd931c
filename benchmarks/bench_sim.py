"""Simulator throughput: physics steps per second (bare stepping and under PD control with a held
object) and demos recorded per second for each robot task, with the expert's success rate before retries.

    python benchmarks/bench_sim.py [--repeats 5] [--demos 4]

Prints medians and min-max over the repeats.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from cnmp_cli import record
from cnmp_cli.sim.world import HOME, World


def steps_per_second(controlled: bool, n: int = 4800) -> float:
    w = World()
    try:
        if controlled:
            w.add_box((0.05, 0.05, 0.08), 1.0, (0.7, 0.1, 0.04))
        t0 = time.perf_counter()
        for i in range(n):
            if controlled:
                w.command(HOME + 0.3 * np.sin(i / 240))
            w.step()
        return n / (time.perf_counter() - t0)
    finally:
        w.close()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--demos", type=int, default=4)
    args = parser.parse_args()
    table = Table(title=f"simulator throughput, median [min-max] of {args.repeats} runs")
    for col in ("measure", "median", "min-max", "expert success before retries"):
        table.add_column(col)

    def row(name, values, extra=""):
        table.add_row(name, f"{np.median(values):,.1f}", f"{min(values):,.1f}-{max(values):,.1f}", extra)

    row("physics steps/s, arm only", [steps_per_second(False) for _ in range(args.repeats)])
    row("physics steps/s, PD control + object", [steps_per_second(True) for _ in range(args.repeats)])
    for task in ("ur10-pick-place", "ur10-containers", "ur10-visual"):
        rates, attempts, successes = [], 0, 0
        for r in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                report = record(task, Path(tmp) / "d.h5", n_demos=args.demos, n_valid=0, seed=r)
            rates.append(report.recorded / report.seconds)
            attempts += report.attempts
            successes += report.successes
        row(f"{task} demos/s", rates, f"{successes}/{attempts}")
    Console().print(table)


if __name__ == "__main__":
    main()
