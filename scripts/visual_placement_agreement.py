"""How far §7.3's still runs place the object, and how much the training seeds agree on it, case by case.

    python scripts/visual_placement_agreement.py SEED_RESULTS [SEED_RESULTS ...]

SEED_RESULTS: the ``results.json`` of a §7.3 seed (``cnmp reproduce ur10-visual``: ``OUT/ur10-visual/
seed-K/results.json``). Every seed draws its cases from the same sequence, so case i is the same scene and
move in every seed. Prints, per seed, the median and 90th percentile of the still runs' placement errors
over its drawn cases, and, over the cases every seed drew, the correlation of those errors between each
pair of seeds (numbered in the order given): near 1, the error belongs to the scene (the same for any
model); near 0, to the model.
"""

import argparse
import json
from itertools import combinations
from pathlib import Path

import numpy as np


def still_errors(path: str) -> dict[int, float]:
    """Case index -> the still run's placement error (cm) of one seed's ``results.json``."""
    cases = json.loads(Path(path).read_text())["cases"]
    return {c["case"]: 100 * c["still"]["placement_error_m"] for c in cases}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+")
    args = parser.parse_args()
    errors = [still_errors(p) for p in args.results]
    for path, seed in zip(args.results, errors, strict=True):
        off = np.array(list(seed.values()))
        print(
            f"{path}: {len(off)} cases, still placed off median {np.median(off):.2f} cm, "
            f"90th percentile {np.percentile(off, 90):.2f} cm"
        )
    common = sorted(set.intersection(*(set(e) for e in errors)))
    for (i, a), (j, b) in combinations(enumerate(errors), 2):
        r = np.corrcoef([a[c] for c in common], [b[c] for c in common])[0, 1]
        print(f"seeds {i} and {j} ({len(common)} cases every seed drew): correlation {r:.2f}")


if __name__ == "__main__":
    main()
