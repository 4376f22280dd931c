"""A sweep's table, one row per setting, its training seeds side by side. Each sweep writes its own
(``sweep.md`` beside ``sweep.csv``, rewritten after every job); several sweeps' tables together:

    python -m cnmp_cli.sweep_table runs/sweeps/<stamp>/sweep.csv [MORE.csv ...] > docs/sweeps/<name>.md

Reads the ``sweep.csv`` files that ``cnmp train -m ...`` writes (one row per job: its overrides and best
validation error) and gives a markdown table: for each setting of the swept keys other than
``trainer.seed``, the median best val_mae over the seeds, every seed's value and the median wall time.
The validation split picks the setting; no test data enters a sweep.
"""

from __future__ import annotations

import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def markdown(paths: list[str | Path]) -> str:
    """The table of the sweeps in ``paths`` (their ``sweep.csv`` files), with a line naming them."""
    rows = []
    for path in paths:
        with open(path, newline="") as fh:
            rows += list(csv.DictReader(fh))
    groups: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        parts = row["overrides"].split()
        key = " ".join(p for p in parts if not p.startswith("trainer.seed="))
        seed = next((p.split("=", 1)[1] for p in parts if p.startswith("trainer.seed=")), "0")
        groups[key].append({**row, "seed": seed})
    files = ", ".join(f"`{p}`" for p in paths)
    lines = [
        f"Sweep {files}: best validation MAE (the valid split, user units), median over seeds.",
        "",
        "| setting | median best val_mae | per seed (seed: value) | median wall |",
        "| --- | --- | --- | --- |",
    ]
    for key, jobs in groups.items():
        jobs.sort(key=lambda j: int(j["seed"]))
        values = [float(j["best_val_mae"]) for j in jobs]
        per_seed = ", ".join(f"{j['seed']}: {float(j['best_val_mae']):.4g}" for j in jobs)
        wall = statistics.median(float(j["wall_s"]) for j in jobs)
        lines.append(f"| `{key}` | {statistics.median(values):.4g} | {per_seed} | {wall:.0f} s |")
    return "\n".join(lines) + "\n"


def run_groups(paths: list[str | Path]) -> dict[str, list[str]]:
    """The run folders of the sweeps in ``paths`` (sweep.csv files) by setting: the overrides less the
    seed, the data and the folders; each sweep's runs in the order of its jobs (a sweep.csv lists them as
    they finished)."""
    groups: dict[str, list[str]] = defaultdict(list)
    for path in paths:
        with open(path, newline="") as fh:
            for row in sorted(csv.DictReader(fh), key=lambda row: int(row["job"])):
                keep = [
                    o
                    for o in row["overrides"].split()
                    if not o.startswith(("trainer.seed=", "task", "data=", "run_dir"))
                ]
                groups[" ".join(keep) or "(task defaults)"].append(row["run_dir"])
    return groups


if __name__ == "__main__":
    sys.stdout.write(markdown(sys.argv[1:]))
