"""How much of a lever-up file's labels a quasi-static rule explains: the prism tips about the edge that
needs the least force.

Lifted at a point P of its rim, a flat convex prism of centroid C starts to turn about the support line L
that needs the least force, F = m g d(C, L) / d(P, L). Over the lines through one corner that ratio is
monotone in the line's angle, so the least one lies on an edge: the rule predicts the two corners of the
edge with the least d(C, L) / d(P, L) as the supports. The file's labels come from PyBullet, where the
force ramps up and the prism moves dynamically. Prints the fraction of lever-ups whose every corner's
label the rule gives (a shape-level case right), and the support counts of the others.

    python scripts/leverup_pivot_rule.py DATA.h5
"""

from __future__ import annotations

import sys
from collections import Counter

import numpy as np

from cnmp_cli.leverup import centroid, load_lever_up


def pivot_supports(corners: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(K,) bool: the two corners of the edge of ``corners`` (K, 2) that a lift at ``point`` (2,) turns the
    prism about under the quasi-static rule."""
    c, k = centroid(corners), len(corners)
    ratios = np.full(k, np.inf)
    for i in range(k):
        a, b = corners[i], corners[(i + 1) % k]
        normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        lever = abs(normal @ (point - a))
        if lever > 1e-9:  # not the edge the point lies on
            ratios[i] = abs(normal @ (c - a)) / lever
    edge = int(np.argmin(ratios))
    out = np.zeros(k, dtype=bool)
    out[[edge, (edge + 1) % k]] = True
    return out


def main(path: str) -> None:
    shapes = load_lever_up(path)
    agree, differ = 0, Counter()
    for s in shapes:
        for point, labels in zip(s.force_points, s.labels, strict=True):
            rule = pivot_supports(s.corners, point)
            if np.array_equal(rule, labels):
                agree += 1
            else:
                differ[int(labels.sum())] += 1
    total = agree + sum(differ.values())
    print(f"{path}: {len(shapes)} shapes, {total} lever-ups")
    print(f"the rule gives every corner's label in {agree}/{total} lever-ups ({100 * agree / total:.1f} %)")
    for n, count in sorted(differ.items()):
        print(f"  differs where the simulation leaves {n} corner(s) on the ground: {count}")


if __name__ == "__main__":
    main(sys.argv[1])
