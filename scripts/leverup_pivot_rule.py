"""How much of a lever-up file's labels a quasi-static rule explains: the prism tips about the edge that
needs the least force.

Lifted at a point P of its rim, a flat convex prism of centroid C starts to turn about the support line L
that needs the least force, F = m g d(C, L) / d(P, L). Over the lines through one corner that ratio is
monotone in the line's angle, so the least one lies on an edge: the rule predicts the two corners of the
edge with the least d(C, L) / d(P, L) as the supports. The file's labels come from PyBullet, where the
force ramps up and the prism moves dynamically. Prints the fraction of lever-ups whose every corner's
label the rule gives (a shape-level case right), and the support counts of the others. With
``--splits``, also the default MLP ShapeCon's shape-level accuracy (``cnmp_cli.leverup.Supports``,
trained on 90 % of the shapes, split as ``learning_curve`` splits them) on the held-out lever-ups whose
labels the rule gives and on the others.

    python scripts/leverup_pivot_rule.py DATA.h5 [--splits 0 1 2]
"""

from __future__ import annotations

import argparse
import warnings
from collections import Counter

import numpy as np

from cnmp_cli.leverup import (
    Shape,
    Supports,
    cases_right,
    centroid,
    classifiers,
    features,
    load_lever_up,
    split_shapes,
)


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


def rule_agrees(shapes: list[Shape]) -> np.ndarray:
    """(cases,) bool per (shape, force point), in ``features``' order: the rule gives every label."""
    return np.array(
        [
            np.array_equal(pivot_supports(s.corners, point), labels)
            for s in shapes
            for point, labels in zip(s.force_points, s.labels, strict=True)
        ]
    )


def learner_by_rule(shapes: list[Shape], split: int, fraction: float = 0.9) -> str:
    """The MLP ShapeCon's shape-level accuracy on held-out lever-ups the rule explains, and on the others."""
    train, test = split_shapes(shapes, fraction, split)  # as learning_curve splits them
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pred = Supports("MLP", classifiers(split)["MLP"], True, split).fit(train).predict(test)
    _, truth, groups = features(test, True)
    right = cases_right(pred, truth, groups)
    agree = rule_agrees(test)
    return (
        f"split {split}: MLP ShapeCon right in {right[agree].sum()}/{agree.sum()} lever-ups the rule gives"
        f" ({100 * right[agree].mean():.1f} %), {right[~agree].sum()}/{(~agree).sum()} of the others"
        f" ({100 * right[~agree].mean():.1f} %); all {100 * right.mean():.1f} %; right on every lever-up"
        f" the rule gives and as now on the others: {100 * (agree | right).mean():.1f} %"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument(
        "--splits", type=int, nargs="*", default=[], help="also score the MLP on these splits"
    )
    args = parser.parse_args()
    shapes = load_lever_up(args.data)
    agree = rule_agrees(shapes)
    labels = [case for s in shapes for case in s.labels]  # in rule_agrees' order
    differ = Counter(int(case.sum()) for case, agrees in zip(labels, agree, strict=True) if not agrees)
    total = len(agree)
    print(f"{args.data}: {len(shapes)} shapes, {total} lever-ups")
    print(
        f"the rule gives every corner's label in {agree.sum()}/{total} lever-ups ({100 * agree.mean():.1f} %)"
    )
    for n, count in sorted(differ.items()):
        print(f"  differs where the simulation leaves {n} corner(s) on the ground: {count}")
    for split in args.splits:
        print(learner_by_rule(shapes, split), flush=True)


if __name__ == "__main__":
    main()
