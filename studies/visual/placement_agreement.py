"""How far §7.3's still runs place the object, and how much the training seeds agree on it, case by case.

    python -m studies.visual.placement_agreement SEED_RESULTS [SEED_RESULTS ...]

SEED_RESULTS: the ``results.json`` of a §7.3 seed (``cnmp reproduce ur10-visual``: ``OUT/ur10-visual/
seed-K/results.json``). Every seed draws its cases from the same sequence, so case i is the same scene and
move in every seed. Prints, per seed, the median and 90th percentile of the still runs' placement errors
over its drawn cases, and, over the cases every seed drew, the correlation of those errors between each
pair of training seeds: near 1, the error belongs to the scene (the same for any
model); near 0, to the model.
"""

import argparse
import json
import sys
from itertools import combinations
from pathlib import Path

import numpy as np


def fail(message: str) -> None:
    """One line on stderr and exit code 2, as the CLI does for bad input."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def load_seed(path: str) -> tuple[int, dict, dict[int, float]]:
    """A §7.3 seed's ``results.json``: its training seed, its protocol, and case index -> the still run's
    placement error (cm)."""
    try:
        results = json.loads(Path(path).read_text())
        errors = {c["case"]: 100 * c["still"]["placement_error_m"] for c in results["cases"]}
        return results["train_seed"], results["protocol"], errors
    except (OSError, ValueError, KeyError, TypeError) as e:
        fail(f"{path}: expected a cnmp reproduce ur10-visual seed's results.json ({type(e).__name__}: {e})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+")
    args = parser.parse_args()
    seeds = {path: load_seed(path) for path in args.results}
    if len({json.dumps(protocol, sort_keys=True) for _, protocol, _ in seeds.values()}) > 1:
        fail("the seeds' results.json were run under different protocols: expected one study")
    errors = {seed: off for seed, _, off in seeds.values()}
    if len(errors) < len(seeds):
        fail("two results.json of the same training seed: expected one per seed")
    for path, (seed, _, off) in seeds.items():
        values = np.array(list(off.values()))
        print(
            f"{path} (training seed {seed}): {len(values)} cases, still placed off median "
            f"{np.median(values):.2f} cm, 90th percentile {np.percentile(values, 90):.2f} cm"
        )
    common = sorted(set.intersection(*(set(e) for e in errors.values())))
    if len(common) < 3:
        fail(f"{len(common)} cases every seed drew: expected at least 3 to correlate")
    for (i, a), (j, b) in combinations(errors.items(), 2):
        r = np.corrcoef([a[c] for c in common], [b[c] for c in common])[0, 1]
        print(f"training seeds {i} and {j} ({len(common)} cases every seed drew): correlation {r:.2f}")


if __name__ == "__main__":
    main()
