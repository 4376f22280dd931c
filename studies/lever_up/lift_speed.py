"""How fast the lever-up's force may ramp, and at what tilt its supports are read, for the simulated labels to
be those of a quasi-static lift (``cnmp_cli.sim.leverup.RAMP_S`` and ``TILT``).

For each ramp (seconds for the upward force to reach twice the prism's weight) and tilt, the first N shapes
that ``cnmp record lever-up --seed S`` draws are levered up at all their force points, and each lever-up's
supports are compared with the quasi-static rule (``cnmp_cli.leverup.pivot_supports``: the prism turns
about the edge that needs the least force). Prints, per setting, the lever-ups the rule gives, the support
counts of the others, how many of those are not near ties (the next edge needs at least 5 % more force:
there the rule is unambiguous), and the simulation time per lever-up. Labels only, no learner: the setting
is chosen on physics, not on the learners' accuracy.

    python -m studies.lever_up.lift_speed [--seed 1] [--shapes 30] [--ramps 2 8 32 64] [--tilts 0.1 0.2]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from cnmp_cli.leverup import NEAR_TIE, centroid, draw_shape, pivot_supports
from cnmp_cli.sim.leverup import RAMP_S, TILT, LeverUpWorld


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="the recording seed (the study's is 0)")
    parser.add_argument("--shapes", type=int, default=30)
    parser.add_argument("--ramps", type=float, nargs="+", default=[2.0, 8.0, 32.0, 64.0])
    parser.add_argument("--tilts", type=float, nargs="+", default=[0.1, 0.2])
    args = parser.parse_args()
    shapes = [draw_shape(args.seed, i) for i in range(args.shapes)]
    print(f"The first {args.shapes} shapes of `cnmp record lever-up --seed {args.seed}`; in use: ramp")
    print(f"{RAMP_S:g} s, tilt {TILT:g} rad. Not near a tie: the next edge needs at least")
    print(f"{100 * NEAR_TIE:g} % more force than the rule's.")
    print()
    head = "the rule gives | others by supports | others not near a tie | s per lever-up"
    print(f"| ramp (s) | tilt (rad) | {head} |")
    print("| --- | --- | --- | --- | --- | --- |")
    world = LeverUpWorld()
    try:
        for ramp in args.ramps:
            for tilt in args.tilts:
                agree = total = clear_off = 0
                supports: Counter = Counter()
                t0 = time.perf_counter()
                for corners, points, _ in shapes:
                    world.set_shape(corners, centroid(corners))
                    for point in points:
                        labels = world.lever_up(point, ramp_s=ramp, tilt=tilt)
                        edge, margin = pivot_supports(corners, point)
                        total += 1
                        if np.array_equal(labels, edge):
                            agree += 1
                        else:
                            supports[int(labels.sum())] += 1
                            clear_off += margin >= NEAR_TIE
                seconds = (time.perf_counter() - t0) / total
                others = ", ".join(f"{n}: {c}" for n, c in sorted(supports.items()))
                print(
                    f"| {ramp:g} | {tilt:g} | {agree}/{total} ({100 * agree / total:.1f} %) | {others} |"
                    f" {clear_off} | {seconds:.3f} |",
                    flush=True,
                )
    finally:
        world.close()


if __name__ == "__main__":
    main()
