"""A sweep's table, one row per setting, its training seeds side by side:

    python scripts/sweep_table.py runs/sweeps/<stamp>/sweep.csv [MORE.csv ...] > docs/sweeps/<name>.md

Reads the ``sweep.csv`` files that ``cnmp train -m ...`` writes (one row per job: its overrides and best
validation error) and prints a markdown table: for each setting of the swept keys other than
``trainer.seed``, the median best val_mae over the seeds, every seed's value and the median wall time.
The validation split picks the setting; no test data enters a sweep.
"""

import csv
import statistics
import sys
from collections import defaultdict


def main(paths: list[str]) -> None:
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
    print(f"Sweep {files}: best validation MAE (the valid split, user units), median over seeds.\n")
    print("| setting | median best val_mae | per seed (seed: value) | median wall |")
    print("| --- | --- | --- | --- |")
    for key, jobs in groups.items():
        jobs.sort(key=lambda j: int(j["seed"]))
        values = [float(j["best_val_mae"]) for j in jobs]
        per_seed = ", ".join(f"{j['seed']}: {float(j['best_val_mae']):.4g}" for j in jobs)
        wall = statistics.median(float(j["wall_s"]) for j in jobs)
        print(f"| `{key}` | {statistics.median(values):.4g} | {per_seed} | {wall:.0f} s |")


if __name__ == "__main__":
    main(sys.argv[1:])
