"""The thesis's two learners (an MLP and an RBF SVM) on either feature set, and how their corner scores
become a case's supports."""

from __future__ import annotations

import numpy as np

from cnmp_cli.errors import CnmpError
from cnmp_cli.leverup.features import force_pose
from cnmp_cli.leverup.shapes import Shape


def features(shapes: list[Shape], with_shape_context: bool):
    """Per (shape, force point, corner): X (N, 2 [+ 200]), y (N,), and group ids (N,) of (shape, point)."""
    rows, labels, groups = [], [], []
    gid = 0
    for s in shapes:
        for point, lab in zip(s.force_points, s.labels, strict=True):
            fp = force_pose(s.corners, point)
            rows.append(np.hstack([fp, s.context]) if with_shape_context else fp)
            labels.append(lab)
            groups.append(np.full(len(lab), gid))
            gid += 1
    return np.vstack(rows), np.concatenate(labels).astype(int), np.concatenate(groups)


def cases_right(pred: np.ndarray, truth: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """(cases,) bool per (shape, force point) case present in ``groups``, in group order: every corner of
    the case is classified right."""
    wrong = np.zeros(groups.max() + 1, dtype=bool)
    np.logical_or.at(wrong, groups, pred != truth)
    return ~wrong[np.unique(groups)]


def shape_accuracy(pred: np.ndarray, truth: np.ndarray, groups: np.ndarray) -> float:
    """The fraction of (shape, force point) cases whose every corner is classified right."""
    return float(cases_right(pred, truth, groups).mean())


MLP = {"hidden_layer_sizes": (50,), "max_iter": 200}  # sklearn MLPClassifier settings beside the thesis's
QUICK_MLP = {"max_iter": 40}  # --quick: a smoke run of the report, not its figures
SVM_C = 10.0
SCALING = "block"  # the shape context standardized as one block ("per-feature": each bin on its own)
MIRROR = False  # True: train on the shapes and their mirror images, score a corner in both (``Supports``)
# how a case's corner scores become its supports: "corner", each corner on its own (the thesis's), or
# "edge", the two corners of the edge whose scores sum highest (a lever-up rests on an edge)
DECODE = "edge"
DECODES = ("corner", "edge")


class BlockScaler:
    """Standardizes the force pose's 2 columns each and the shape context's columns as one block (one mean,
    one std): a histogram's rare bins are not blown up to unit variance. Rows (N, 2 [+ 200])."""

    def __init__(self, singles: int = 2) -> None:
        self.singles = singles

    def fit(self, x: np.ndarray, y=None) -> BlockScaler:
        self.mean_, self.std_ = x[:, : self.singles].mean(0), x[:, : self.singles].std(0)
        rest = x[:, self.singles :]
        self.block_ = (float(rest.mean()), float(rest.std())) if rest.size else (0.0, 1.0)
        return self

    def transform(self, x: np.ndarray) -> np.ndarray:
        singles = (x[:, : self.singles] - self.mean_) / np.where(self.std_ > 0, self.std_, 1.0)
        mean, std = self.block_
        return np.hstack([singles, (x[:, self.singles :] - mean) / (std if std > 0 else 1.0)])

    def fit_transform(self, x: np.ndarray, y=None) -> np.ndarray:
        return self.fit(x).transform(x)

    def get_params(self, deep: bool = True) -> dict:
        return {"singles": self.singles}

    def set_params(self, **params) -> BlockScaler:
        unknown = set(params) - {"singles"}
        if unknown:
            raise ValueError(f"BlockScaler: unknown parameters {sorted(unknown)}, expected 'singles'")
        self.singles = params.get("singles", self.singles)
        return self


def classifiers(seed: int = 0, mlp: dict | None = None, scaling: str | None = None) -> dict:
    """The thesis's two learners: an MLP of 50 sigmoid units (cross-entropy) and an RBF SVM, each after
    ``scaling`` of its inputs (default ``SCALING``; "block": ``BlockScaler``; "per-feature": every column
    standardized); ``mlp`` overrides ``MLP``'s MLPClassifier settings (``studies/lever_up/sweep.py``)."""
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    scaling = SCALING if scaling is None else scaling
    if scaling not in ("block", "per-feature"):
        raise ValueError(f"scaling {scaling!r}: expected 'block' or 'per-feature'")
    scaler = BlockScaler if scaling == "block" else StandardScaler
    return {
        "MLP": make_pipeline(
            scaler(),
            MLPClassifier(activation="logistic", random_state=seed, **(MLP | (mlp or {}))),
        ),
        "SVM": make_pipeline(scaler(), SVC(C=SVM_C, gamma="scale")),
    }


SVM_MAX_ROWS = 4000  # an RBF SVM is quadratic in its training rows: it trains on a seeded subsample


class Supports:
    """One learner on one feature set: ``fit`` on training shapes, ``predict`` (N,) 0/1 per corner row of
    ``features(shapes)``; with ``mirror``, as ``MIRROR`` says, and decoded as ``decode`` (``DECODE``). A
    learner given one class predicts it."""

    def __init__(
        self,
        name: str,
        model,
        with_shape_context: bool,
        seed: int,
        mirror: bool | None = None,
        decode: str | None = None,
    ):
        self.name, self.model, self.with_sc, self.seed = name, model, with_shape_context, seed
        self.mirror = MIRROR if mirror is None else mirror
        self.decode = DECODE if decode is None else decode
        if self.decode not in DECODES:
            raise CnmpError(f"decode {self.decode!r}: expected one of {', '.join(DECODES)}")

    def fit(self, shapes: list[Shape]) -> Supports:
        x, y, _ = features(shapes + [s.image for s in shapes] if self.mirror else shapes, self.with_sc)
        self.constant = int(y[0]) if len(np.unique(y)) < 2 else None
        if self.constant is None:
            if self.name == "SVM" and len(y) > SVM_MAX_ROWS:
                keep = np.random.default_rng(self.seed).choice(len(y), SVM_MAX_ROWS, replace=False)
                x, y = x[keep], y[keep]
            self.model.fit(x, y)
        return self

    def _score(self, shapes: list[Shape]) -> np.ndarray:
        """(N,) > 0 where a corner is predicted to support: the MLP's probability less 0.5, the SVM's
        decision function."""
        x, _, _ = features(shapes, self.with_sc)
        if hasattr(self.model, "decision_function"):  # the SVM's; a pipeline has it where its model does
            return self.model.decision_function(x)
        return self.model.predict_proba(x)[:, 1] - 0.5

    def score(self, shapes: list[Shape]) -> np.ndarray:
        """(N,) per corner row of ``features(shapes)``, > 0 where it is predicted to support; with mirror
        images, the mean of the corner's scores in the shape and in the shape's image."""
        score = self._score(shapes)
        if self.mirror:  # each case's corners come reversed in the image: turn them back
            image = self._score([s.image for s in shapes])
            score = (score + np.concatenate([c[::-1] for c in np.split(image, _case_starts(shapes))])) / 2
        return score

    def predict(self, shapes: list[Shape], decode: str | None = None) -> np.ndarray:
        """(N,) 0/1 per corner row, decoded as ``decode`` (default this learner's); a learner that saw one
        class predicts it for every corner, whatever the decoding."""
        decode = decode or self.decode
        if decode not in DECODES:
            raise CnmpError(f"decode {decode!r}: expected one of {', '.join(DECODES)}")
        if self.constant is not None:
            return np.full(sum(s.labels.size for s in shapes), self.constant)
        score = self.score(shapes)
        if decode == "corner":
            return (score > 0).astype(int)
        out = []
        for case in np.split(score, _case_starts(shapes)):  # edge i joins corners i and i + 1
            edge = int(np.argmax(case + np.roll(case, -1)))
            supports = np.zeros(len(case), dtype=int)
            supports[[edge, (edge + 1) % len(case)]] = 1
            out.append(supports)
        return np.concatenate(out)


def _case_starts(shapes: list[Shape]) -> np.ndarray:
    """Where each (shape, force point) case after the first starts among ``features(shapes)``' rows."""
    return np.cumsum([len(s.corners) for s in shapes for _ in s.force_points])[:-1]


def fit_and_score(
    train: list[Shape],
    test: list[Shape],
    seed: int = 0,
    mlp: dict | None = None,
    scaling: str | None = None,
    mirror: bool | None = None,
    decode: str | None = None,
) -> dict:
    """{(learner, features): (corner accuracy, shape accuracy, shape accuracy decoded per corner)} on
    ``test`` after training on ``train``; the first two decoded as ``decode`` (``Supports``)."""
    out = {}
    for feats, with_sc in (("ForcePose", False), ("ShapeCon", True)):
        _, y_te, g_te = features(test, with_sc)
        for name, model in classifiers(seed, mlp, scaling).items():
            supports = Supports(name, model, with_sc, seed, mirror, decode).fit(train)
            pred, per_corner = supports.predict(test), supports.predict(test, "corner")
            out[(name, feats)] = (
                float((pred == y_te).mean()),
                shape_accuracy(pred, y_te, g_te),
                shape_accuracy(per_corner, y_te, g_te),
            )
    return out
