"""How much of a lever-up file's labels a quasi-static rule explains: the prism tips about the edge that
needs the least force.

Lifted at a point P of its rim, a flat convex prism of centroid C starts to turn about the support line L
that needs the least force, F = m g d(C, L) / d(P, L). Over the lines through one corner that ratio is
monotone in the line's angle, so the least one lies on an edge: the rule (``cnmp_cli.leverup.
pivot_supports``) predicts the two corners of the edge with the least d(C, L) / d(P, L) as the supports.
The file's labels come from PyBullet, where the force ramps up (``cnmp_cli.sim.leverup.RAMP_S``, slowly
since 2026-12-24) and the prism moves dynamically. Prints the fraction of lever-ups whose every corner's
label the rule gives (a shape-level case right), the support counts of the others, and how many of those
are near ties. With ``--splits``, also the default MLP ShapeCon's shape-level accuracy
(``cnmp_cli.leverup.Supports``, trained on 90 % of the shapes, split as ``learning_curve`` splits them) on
the held-out lever-ups whose labels the rule gives and on the others.

    python -m studies.lever_up.pivot_rule DATA.h5 [--splits 0 1 2]
"""

from __future__ import annotations

import argparse
import warnings
from collections import Counter

import numpy as np

from cnmp_cli.leverup import (
    NEAR_TIE,
    Shape,
    Supports,
    cases_right,
    classifiers,
    features,
    load_lever_up,
    pivot_supports,
    split_shapes,
)


def rule_agrees(shapes: list[Shape]) -> tuple[np.ndarray, np.ndarray]:
    """Per (shape, force point), in ``features``' order: whether the rule gives every label (cases,) bool,
    and the rule's margin (cases,) (``pivot_supports``)."""
    rule = [
        (pivot_supports(s.corners, point), labels)
        for s in shapes
        for point, labels in zip(s.force_points, s.labels, strict=True)
    ]
    agree = np.array([np.array_equal(edge, labels) for (edge, _), labels in rule])
    return agree, np.array([margin for (_, margin), _ in rule])


def learner_by_rule(shapes: list[Shape], split: int, fraction: float = 0.9) -> str:
    """The MLP ShapeCon's shape-level accuracy on held-out lever-ups the rule explains, and on the others."""
    train, test = split_shapes(shapes, fraction, split)  # as learning_curve splits them
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pred = Supports("MLP", classifiers(split)["MLP"], True, split).fit(train).predict(test)
    _, truth, groups = features(test, True)
    right = cases_right(pred, truth, groups)
    agree, _ = rule_agrees(test)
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
    agree, margin = rule_agrees(shapes)
    labels = [case for s in shapes for case in s.labels]  # in rule_agrees' order
    differ = Counter(int(case.sum()) for case, agrees in zip(labels, agree, strict=True) if not agrees)
    total = len(agree)
    print(f"{args.data}: {len(shapes)} shapes, {total} lever-ups")
    print(
        f"the rule gives every corner's label in {agree.sum()}/{total} lever-ups ({100 * agree.mean():.1f} %)"
    )
    for n, count in sorted(differ.items()):
        print(f"  differs where the simulation leaves {n} corner(s) on the ground: {count}")
    near = margin[~agree] < NEAR_TIE
    print(
        f"of the {(~agree).sum()} it does not give, {near.sum()} are near ties (the next edge needs less than"
        f" {100 * NEAR_TIE:g} % more force) and {(~near).sum()} are not; the rule's margin there, median"
        f" {np.median(margin[~agree]) if (~agree).any() else float('nan'):.3f}"
    )
    for split in args.splits:
        print(learner_by_rule(shapes, split), flush=True)


if __name__ == "__main__":
    main()
