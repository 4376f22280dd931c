"""Held-out accuracy: learning curves over the fraction of training shapes, and the train-on-one-type
matrices."""

from __future__ import annotations

import numpy as np

from cnmp_cli.leverup.learners import Supports, classifiers, features, fit_and_score, shape_accuracy
from cnmp_cli.leverup.shapes import Shape


def split_shapes(shapes: list[Shape], fraction: float, split_seed: int) -> tuple[list[Shape], list[Shape]]:
    """(training, held-out) shapes: ``fraction`` of them drawn at random from ``split_seed`` (at least one
    on each side); every fraction of one seed shares one order, so a larger one adds shapes."""
    order = np.random.default_rng(split_seed).permutation(len(shapes))
    n_train = max(1, min(len(shapes) - 1, int(round(fraction * len(shapes)))))
    return [shapes[i] for i in order[:n_train]], [shapes[i] for i in order[n_train:]]


def learning_curve(
    shapes: list[Shape],
    fractions,
    seed: int = 0,
    split_seed: int | None = None,
    mlp: dict | None = None,
    scaling: str | None = None,
    mirror: bool | None = None,
    decode: str | None = None,
) -> list[dict]:
    """Shape-level and corner-level accuracy on held-out shapes, training on each fraction of shapes
    (the split drawn from ``split_seed``, default ``seed``; the learners from ``seed``); ``shape_acc``
    decoded as ``decode``, ``shape_acc_per_corner`` each corner on its own (the thesis's decision)."""
    rows = []
    for frac in fractions:
        train, test = split_shapes(shapes, frac, seed if split_seed is None else split_seed)
        n_train = len(train)
        scores = fit_and_score(train, test, seed, mlp, scaling, mirror, decode)
        for (learner, feats), (corner, shape, per_corner) in scores.items():
            rows.append(
                {
                    "fraction": frac,
                    "learner": learner,
                    "features": feats,
                    "corner_acc": corner,
                    "shape_acc": shape,
                    "shape_acc_per_corner": per_corner,
                    "n_train": n_train,
                    "n_test": len(test),
                }
            )
    return rows


def type_halves(shapes: list[Shape], seed: int = 0) -> dict[int, tuple[list[Shape], list[Shape]]]:
    """{corners: (training shapes, held-out shapes)}: each polygon type's shapes split in two at random
    (``seed``), the held-out half at least one shape where the type has two."""
    rng = np.random.default_rng([seed, 31])
    halves = {}
    for k in sorted({len(s.corners) for s in shapes}):
        group = [shapes[i] for i in rng.permutation([i for i, s in enumerate(shapes) if len(s.corners) == k])]
        n_train = max(1, len(group) // 2) if len(group) > 1 else 1
        halves[k] = (group[:n_train], group[n_train:])
    return halves


def type_matrix(
    shapes: list[Shape],
    learner: str = "MLP",
    seed: int = 0,
    split_seed: int | None = None,
    mlp: dict | None = None,
    scaling: str | None = None,
    mirror: bool | None = None,
    decode: str | None = None,
) -> dict:
    """Train on the training half of one polygon type, test on the remaining polygons of each type (the
    held-out half of the same type, every shape of another): {features: (types, (T, T))} shape-level
    accuracies (NaN where a type has no held-out shape); ``mlp`` and ``scaling`` as ``classifiers`` takes
    them, ``mirror`` and ``decode`` as ``Supports``."""
    halves = type_halves(shapes, seed if split_seed is None else split_seed)
    types = list(halves)
    out = {}
    for feats, with_sc in (("ForcePose", False), ("ShapeCon", True)):
        matrix = np.full((len(types), len(types)), np.nan)
        for i, k_train in enumerate(types):
            model = classifiers(seed, mlp, scaling)[learner]
            supports = Supports(learner, model, with_sc, seed, mirror, decode).fit(halves[k_train][0])
            for j, k_test in enumerate(types):
                test = (
                    halves[k_test][1]
                    if k_test == k_train
                    else [s for s in shapes if len(s.corners) == k_test]
                )
                if not test:
                    continue
                _, y_te, g_te = features(test, with_sc)
                matrix[i, j] = shape_accuracy(supports.predict(test), y_te, g_te)
        out[feats] = (types, matrix)
    return out
