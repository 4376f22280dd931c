"""Whether the lever-up simulator is mirror symmetric, as ``cnmp_cli.leverup.MIRROR`` assumes: each shape's
mirror image (``mirrored``) is levered up again at the mirrored force points, and its supports are compared
with the mirror image of the file's labels. Prints how many lever-ups (and corners) agree.

    python -m studies.lever_up.mirror_check DATA.h5 [--shapes N]
"""

from __future__ import annotations

import argparse

import numpy as np

from cnmp_cli.leverup import centroid, load_lever_up, mirrored
from cnmp_cli.sim.leverup import LeverUpWorld


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--shapes", type=int, default=None, help="the first N shapes (default: all)")
    args = parser.parse_args()
    shapes = load_lever_up(args.data)[: args.shapes]
    world = LeverUpWorld()
    cases = agree = corners = corners_agree = 0
    try:
        for shape in shapes:
            image = mirrored(shape)
            world.set_shape(image.corners, centroid(image.corners))
            for point, labels in zip(image.force_points, image.labels, strict=True):
                simulated = world.lever_up(point)
                cases += 1
                agree += bool(np.array_equal(simulated, labels))
                corners += len(labels)
                corners_agree += int((simulated == labels).sum())
    finally:
        world.close()
    print(f"{args.data}: {len(shapes)} shapes, {cases} lever-ups simulated again on their mirror images")
    print(f"rest on the mirrored corners: {agree}/{cases} lever-ups ({100 * agree / cases:.1f} %),")
    print(f"{corners_agree}/{corners} corners")


if __name__ == "__main__":
    main()
