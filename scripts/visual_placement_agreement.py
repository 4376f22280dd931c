"""How far §7.3's still runs place the object, and how much the training seeds agree on it, case by case.

    python scripts/visual_placement_agreement.py SEED_RESULTS [SEED_RESULTS ...]

SEED_RESULTS: the ``results.json`` of a §7.3 seed (``cnmp reproduce ur10-visual``: ``OUT/ur10-visual/
seed-K/results.json``). Every seed draws its cases from the same sequence, so case i is the same scene and
move in every seed. Prints, per seed, the median and 90th percentile of the still runs' placement errors
over its drawn cases, and, over the cases every seed drew, the correlation of those errors between each
pair of training seeds: near 1, the error belongs to the scene (the same for any
model); near 0, to the model.
"""

import argparse
import json
from itertools import combinations
from pathlib import Path

import numpy as np


def still_errors(results: dict) -> dict[int, float]:
    """Case index -> the still run's placement error (cm) of one seed's ``results``."""
    return {c["case"]: 100 * c["still"]["placement_error_m"] for c in results["cases"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+")
    args = parser.parse_args()
    seeds = {path: json.loads(Path(path).read_text()) for path in args.results}
    if len({json.dumps(r["protocol"], sort_keys=True) for r in seeds.values()}) > 1:
        raise SystemExit("the seeds' results.json were run under different protocols: expected one study")
    errors = {r["train_seed"]: still_errors(r) for r in seeds.values()}
    for path, results in seeds.items():
        off = np.array(list(still_errors(results).values()))
        print(
            f"{path} (training seed {results['train_seed']}): {len(off)} cases, still placed off median "
            f"{np.median(off):.2f} cm, 90th percentile {np.percentile(off, 90):.2f} cm"
        )
    common = sorted(set.intersection(*(set(e) for e in errors.values())))
    if len(common) < 3:
        raise SystemExit(f"{len(common)} cases every seed drew: expected at least 3 to correlate")
    for (i, a), (j, b) in combinations(errors.items(), 2):
        r = np.corrcoef([a[c] for c in common], [b[c] for c in common])[0, 1]
        print(f"training seeds {i} and {j} ({len(common)} cases every seed drew): correlation {r:.2f}")


if __name__ == "__main__":
    main()
