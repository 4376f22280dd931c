"""The thesis's chapter 3: which corners of a flat object support it when it is levered up at a point of
one of its edges, predicted from the force point alone (ForcePose) or with shape contexts (ShapeCon).

- ``random_polygon``: 3-10 corners on a circle of radius 20 cm, scaled by a factor in [1, 3], ordered by
  angle (§3.1.4); ``lever_up``: the prism lies flat on a plane in PyBullet, an upward force at the point
  grows slowly (``RAMP_S``) until the prism has tilted by ``TILT`` rad, and the corners still on the ground
  are the labels; ``pivot_supports``: the quasi-static rule those labels follow but for near ties.
- ``shape_context``: per corner a log-polar histogram (10 rings x 20 wedges, the first wedge along the edge
  to the next corner) of contour points sampled uniformly along the edges, the shape scaled to fit a 1x1
  window by its diameter, normalized to sum to one (200 features); ``force_pose``: the force point in
  each corner's frame (origin at the corner, y towards the previous corner), scaled like the shape.
- ``record_lever_up`` writes ``/shapes/shape_<i>/{corners, force_points, force_edges, labels}`` (HDF5, a
  sibling of the demonstration format, ``format="cnmp-lever-up"``); ``fit_and_score`` trains an MLP (50
  sigmoid units, cross-entropy) and an SVM on both feature sets (the shape context scaled as one block:
  ``BlockScaler``) and reports corner- and shape-level accuracy.
- ``MIRROR`` (off by default): a lever-up is mirror symmetric, so the learners may train on the training
  shapes and their mirror images (``mirrored``), a corner's score the mean of its scores in the shape and in
  the shape's mirror image, where it is seen from its other neighbour.
- ``DECODE``: a lever-up rests on an edge, so a case's supports are the two corners of the edge whose
  scores sum highest ("edge"); the thesis classifies each corner on its own ("corner").

Shapes: K corners, F force points (5 per edge), 200 shape-context features.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli.errors import CnmpError
from cnmp_cli.outputs import LEVER_UP as LEVER_UP_FILE
from cnmp_cli.outputs import claim
from cnmp_cli.sim.leverup import RAMP_S, THICKNESS, TILT

FORMAT = "cnmp-lever-up"
RADIUS = 0.2  # m, the circle the corners are picked on (before scaling)
POINTS_PER_EDGE = 5
RINGS, WEDGES = 10, 20


# --- shapes and the simulator ----------------------------------------------------------------------------
def random_polygon(rng: np.random.Generator, n_corners: int | None = None) -> np.ndarray:
    """Corners (K, 2) in metres, counter-clockwise by angle, centred on the circle's centre."""
    k = int(rng.integers(3, 11)) if n_corners is None else n_corners
    while True:
        angles = np.sort(rng.uniform(0, 2 * math.pi, k))
        gaps = np.diff(np.append(angles, angles[0] + 2 * math.pi))
        if gaps.min() > 0.15 and gaps.max() < math.pi - 0.05:  # no sliver corner; the centre is inside
            break
    scale = rng.uniform(1.0, 3.0)
    return (RADIUS * scale * np.stack([np.cos(angles), np.sin(angles)], axis=1)).astype(np.float64)


def force_points(rng: np.random.Generator, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """5 random points on every edge: points (F, 2) and the edge index of each (F,), edge i = i -> i+1."""
    k = len(corners)
    edges = np.repeat(np.arange(k), POINTS_PER_EDGE)
    s = rng.uniform(0.05, 0.95, len(edges))
    a, b = corners[edges], corners[(edges + 1) % k]
    return a + s[:, None] * (b - a), edges


def draw_shape(seed: int, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shape ``index`` of a recording with ``seed``: corners (K, 2), force points (F, 2), their edges (F,)."""
    rng = np.random.default_rng([seed, index])
    corners = random_polygon(rng)
    points, edges = force_points(rng, corners)
    return corners, points, edges


def centroid(corners: np.ndarray) -> np.ndarray:
    """Area centroid (2,) of a simple polygon."""
    x, y = corners[:, 0], corners[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6 * area)


def pivot_ratios(corners: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The quasi-static lift about each edge (K,), edge i = i -> i+1: the force, in units of the prism's
    weight, that turns it about that edge when applied at ``point`` (2,) of its rim, d(C, L) / d(P, L) for
    the centroid C and the edge's line L; inf for the edge the point lies on."""
    c, k = centroid(corners), len(corners)
    ratios = np.full(k, np.inf)
    for i in range(k):
        a, b = corners[i], corners[(i + 1) % k]
        normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        lever = abs(normal @ (point - a))
        if lever > 1e-9:
            ratios[i] = abs(normal @ (c - a)) / lever
    return ratios


NEAR_TIE = 0.05  # a rule's margin below this: the two edges need about the same force


def pivot_supports(corners: np.ndarray, point: np.ndarray) -> tuple[np.ndarray, float]:
    """The quasi-static rule: a flat convex prism lifted slowly at ``point`` (2,) starts to turn about the
    support line that needs the least force, and over the lines through one corner that force is monotone
    in the line's angle, so the least lies on an edge. Returns the two corners of that edge (K,) bool and
    the rule's margin: how much more force the next edge needs, relative (0: a tie, where the prism may
    turn about their common corner)."""
    ratios = pivot_ratios(corners, point)
    first, second = np.sort(ratios)[:2]
    edge = int(np.argmin(ratios))
    out = np.zeros(len(corners), dtype=bool)
    out[[edge, (edge + 1) % len(corners)]] = True
    return out, float(second / first - 1)


# --- features --------------------------------------------------------------------------------------------
def normalized(corners: np.ndarray) -> tuple[np.ndarray, float]:
    """The shape scaled to fit a 1x1 window by its diameter (the largest corner-to-corner distance is 1,
    a measure that does not change when the shape turns): corners (K, 2) from the first corner, scale."""
    span = float(np.linalg.norm(corners[:, None] - corners[None], axis=-1).max())
    return (corners - corners[0]) / span, span


def contour(corners: np.ndarray, n: int = 200) -> np.ndarray:
    """n points (n, 2) sampled uniformly along the closed polygon's edges."""
    closed = np.vstack([corners, corners[:1]])
    lengths = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.linspace(0, lengths.sum(), n, endpoint=False)
    edge = np.minimum(np.searchsorted(np.cumsum(lengths), s, side="right"), len(corners) - 1)
    start = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    frac = (s - start[edge]) / lengths[edge]
    return closed[edge] + frac[:, None] * (closed[edge + 1] - closed[edge])


def shape_context(corners: np.ndarray, n_points: int = 200) -> np.ndarray:
    """Per corner, the log-polar histogram (K, RINGS * WEDGES) of the contour, normalized to sum to 1."""
    shape, _ = normalized(corners)
    points = contour(shape, n_points)
    k = len(shape)
    out = np.zeros((k, RINGS * WEDGES))
    edges_r = np.logspace(np.log10(1 / 64), np.log10(np.sqrt(2)), RINGS + 1)
    for i in range(k):
        d = points - shape[i]
        r = np.linalg.norm(d, axis=1)
        keep = r > 1e-9
        ref = shape[(i + 1) % k] - shape[i]
        # the points on the edge to the next corner lie on the first wedge's boundary: keep them inside it
        angle = (np.arctan2(d[keep, 1], d[keep, 0]) - math.atan2(ref[1], ref[0]) + 1e-9) % (2 * math.pi)
        ring = np.clip(np.searchsorted(edges_r, r[keep]) - 1, 0, RINGS - 1)
        wedge = np.minimum((angle / (2 * math.pi) * WEDGES).astype(int), WEDGES - 1)
        np.add.at(out[i], ring * WEDGES + wedge, 1.0)
        out[i] /= out[i].sum()
    return out


def force_pose(corners: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The force point in every corner's frame (K, 2): origin at corner i, y towards corner i-1, x to its
    right-hand side; divided by the shape's scale (Table 3.1)."""
    _, span = normalized(corners)
    y_axis = np.roll(corners, 1, axis=0) - corners
    y_axis /= np.linalg.norm(y_axis, axis=1, keepdims=True)
    x_axis = np.stack([y_axis[:, 1], -y_axis[:, 0]], axis=1)
    d = (point[None, :] - corners) / span
    return np.stack([(d * x_axis).sum(1), (d * y_axis).sum(1)], axis=1)


# --- the dataset -----------------------------------------------------------------------------------------
@dataclass
class Shape:
    corners: np.ndarray  # (K, 2) m
    force_points: np.ndarray  # (F, 2) m
    force_edges: np.ndarray  # (F,)
    labels: np.ndarray  # (F, K) bool: corner supports the lever-up at that force point

    @cached_property
    def context(self) -> np.ndarray:
        """The shape context of every corner (K, 200), computed once per shape."""
        return shape_context(self.corners)

    @cached_property
    def image(self) -> Shape:
        """``mirrored(self)``, made once per shape (with its shape context)."""
        return mirrored(self)


def mirrored(shape: Shape) -> Shape:
    """The mirror image of ``shape`` (x -> -x), its corners reversed so that they stay counter-clockwise:
    corner j of the image is corner K-1-j of the shape, and so are the labels' columns."""
    flip = np.array([-1.0, 1.0])
    k = len(shape.corners)
    return Shape(
        (shape.corners * flip)[::-1].copy(),
        shape.force_points * flip,
        (k - 2 - shape.force_edges) % k,  # edge i -> i+1 of the image is edge K-2-i of the shape
        shape.labels[:, ::-1].copy(),
    )


def record_lever_up(
    path: str | Path,
    n_shapes: int = 100,
    seed: int = 0,
    on_shape: Callable[[int, int], None] | None = None,
    force: bool = False,
) -> tuple[Path, float]:
    """Simulate ``n_shapes`` random shapes x 5 force points per edge and write them; (path, seconds).
    Written to a temporary file and renamed when complete, so an interrupted run leaves no broken file;
    an existing ``path`` of another kind is replaced then, only with ``force``."""
    path = Path(path)
    claim(path, LEVER_UP_FILE, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    from cnmp_cli.sim.leverup import LeverUpWorld

    world = LeverUpWorld()
    t0 = time.perf_counter()
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = 1
            f.attrs["settings"] = json.dumps(
                {
                    "seed": seed,
                    "radius_m": RADIUS,
                    "thickness_m": THICKNESS,
                    "tilt_rad": TILT,
                    "ramp_s": RAMP_S,
                    "points_per_edge": POINTS_PER_EDGE,
                }
            )
            group = f.create_group("shapes")
            for i in range(n_shapes):
                corners, points, edges = draw_shape(seed, i)
                world.set_shape(corners, centroid(corners))
                labels = np.stack([world.lever_up(pt) for pt in points])
                g = group.create_group(f"shape_{i}")
                g["corners"], g["force_points"], g["force_edges"] = corners, points, edges
                g["labels"] = labels.astype(np.uint8)
                if on_shape:
                    on_shape(i + 1, n_shapes)
        claim(path, LEVER_UP_FILE, force, remove=True)
        os.replace(tmp, path)
    finally:
        world.close()
        tmp.unlink(missing_ok=True)
    return path, time.perf_counter() - t0


def recorded_lift(path: str | Path) -> dict:
    """The lift a lever-up file was recorded with: {"ramp_s": s or None (files before the setting: 2 s),
    "tilt_rad": rad}."""
    with h5py.File(path, "r") as f:
        settings = json.loads(f.attrs.get("settings", "{}"))
    return {"ramp_s": settings.get("ramp_s"), "tilt_rad": settings.get("tilt_rad")}


def records_this_lift(path: str | Path) -> bool:
    """Whether ``path`` was recorded with the lift in use (``RAMP_S``, ``TILT``)."""
    return recorded_lift(path) == {"ramp_s": RAMP_S, "tilt_rad": TILT}


def load_lever_up(path: str | Path) -> list[Shape]:
    """Read and validate a lever-up file; a CnmpError naming the file and what is wrong otherwise."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CnmpError(f"{path}: not a lever-up file (format attribute {FORMAT!r} missing)")
            shapes = []
            for name in sorted(f["shapes"], key=lambda n: int(n.split("_")[1])):
                g = f["shapes"][name]
                s = Shape(g["corners"][()], g["force_points"][()], g["force_edges"][()], g["labels"][()] > 0)
                k, n = len(s.corners), len(s.force_points)
                if s.corners.shape != (k, 2) or s.labels.shape != (n, k) or not np.isfinite(s.corners).all():
                    raise CnmpError(
                        f"{path}: shapes/{name} has inconsistent shapes or NaN, expected corners "
                        "(K, 2), force_points (F, 2), labels (F, K)"
                    )
                shapes.append(s)
    except OSError as exc:
        raise CnmpError(f"{path}: cannot read as HDF5 ({exc})") from exc
    except KeyError as exc:
        raise CnmpError(f"{path}: missing {exc}, expected /shapes/shape_<i>/...") from exc
    if not shapes:
        raise CnmpError(f"{path}: holds no shapes")
    return shapes


# --- learning --------------------------------------------------------------------------------------------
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


# --- the report (Figures 3.7-3.13) -----------------------------------------------------------------------
THESIS = {
    "ForcePose": "76 % (shape level)",
    "ShapeCon": "about 35 points above ForcePose; 72 % at 10 % of the data rising to 90 % at 90 %",
}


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


def write_report(
    data: str | Path, out: str | Path, quick: bool = False, seed: int = 0, split_seed: int | None = None
) -> Path:
    """The chapter-3 report: learning curves, the train-on-one-type matrices, the learning-space scatter;
    the learners drawn from ``seed``, the training and test shapes from ``split_seed`` (default ``seed``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = load_lever_up(data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fractions = [0.1, 0.5, 0.9] if quick else [0.1, 0.3, 0.5, 0.7, 0.9]
    mlp = MLP | (QUICK_MLP if quick else {})
    import warnings

    from sklearn.exceptions import ConvergenceWarning

    with warnings.catch_warnings():  # the MLP runs its fixed epochs; that it could go on is expected
        warnings.simplefilter("ignore", ConvergenceWarning)
        curve = learning_curve(shapes, fractions, seed, split_seed, mlp)
        matrices = type_matrix(shapes, "MLP", seed, split_seed, mlp)
    # learning curves (Figures 3.10, 3.11)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, learner in zip(axes, ("MLP", "SVM"), strict=True):
        for feats in ("ForcePose", "ShapeCon"):
            pts = [
                (r["fraction"], r["shape_acc"])
                for r in curve
                if r["learner"] == learner and r["features"] == feats
            ]
            ax.plot(*zip(*pts, strict=True), "o-", label=feats)
        ax.set_title(f"{learner}: shape-level accuracy on held-out shapes")
        ax.set_xlabel("fraction of shapes used for training")
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("accuracy")
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=110)
    plt.close(fig)
    # train-on-one-type matrices (Figures 3.12, 3.13)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, feats in zip(axes, ("ForcePose", "ShapeCon"), strict=True):
        types, matrix = matrices[feats]
        im = ax.imshow(matrix, vmin=0, vmax=1, cmap="viridis")
        ax.set_xticks(range(len(types)), types)
        ax.set_yticks(range(len(types)), types)
        ax.set_xlabel("corners of the test shapes")
        ax.set_ylabel("corners of the training shapes")
        ax.set_title(f"MLP, {feats}")
        for i in range(len(types)):
            for j in range(len(types)):
                ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.savefig(out / "type_matrix.png", dpi=110)
    plt.close(fig)
    # the learning space (Figures 3.7-3.9): force points in the corner frame, by label
    x, y, _ = features(shapes, False)
    fig, ax = plt.subplots(figsize=(5, 5))
    for label, color in ((0, "tab:gray"), (1, "tab:red")):
        sel = y == label
        ax.scatter(x[sel, 0], x[sel, 1], s=3, c=color, alpha=0.4, label=["not support", "support"][label])
    ax.set_xlabel("force point x in the corner frame (shape scale)")
    ax.set_ylabel("force point y (towards the previous corner)")
    ax.legend(markerscale=4)
    fig.tight_layout()
    fig.savefig(out / "learning_space.png", dpi=110)
    plt.close(fig)

    n_cases = sum(len(s.force_points) for s in shapes)
    seconds = time.perf_counter() - t0
    lines = [
        "# Lever-up support prediction with shape contexts (thesis chapter 3)",
        "",
        f"Data: `{os.path.relpath(data, out)}` (from this report's folder), {len(shapes)} shapes, "
        f"{n_cases} lever-ups, "
        f"{sum(s.labels.size for s in shapes)} corner labels; support rate "
        f"{np.mean(np.concatenate([s.labels.ravel() for s in shapes])):.2f}. "
        f"Run time {seconds:.0f} s"
        + (" (--quick)." if quick else ".")
        + f" The MLP trains at most {mlp['max_iter']} epochs (Adam)"
        + (", stopped early on a tenth of its training rows" if mlp.get("early_stopping") else "")
        + f"; the SVM (RBF, C = {SVM_C:g}) on at most "
        f"{SVM_MAX_ROWS} corner rows"
        " (a seeded subsample). Inputs: "
        + (
            "the force pose standardized per column, the shape context as one block (one mean, one std)."
            if SCALING == "block"
            else "every column standardized."
        )
        + (
            " The learners train on the training shapes and their mirror images, and a corner's score is"
            " the mean of its scores in the shape and in its mirror image (`MIRROR`)."
            if MIRROR
            else ""
        )
        + (
            " A case's supports are the two corners of the edge whose corner scores sum highest (`DECODE`:"
            " a lever-up rests on an edge); the thesis decides each corner on its own, and the table gives"
            " that decision's accuracy too, from the same learners."
            if DECODE == "edge"
            else ""
        )
        + " Shapes are split into training and test shapes at random (seeded).",
        "",
        "## Learning curve (Figures 3.10, 3.11): shape-level accuracy on held-out shapes",
        "",
        "A case counts as right only when every corner of the shape is classified right."
        + (" In brackets: each corner decided on its own (the thesis's)." if DECODE == "edge" else ""),
        "",
        "| fraction | train / test shapes | MLP ForcePose | MLP ShapeCon | SVM ForcePose | SVM ShapeCon |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for frac in fractions:
        cell = {(r["learner"], r["features"]): r for r in curve if r["fraction"] == frac}
        any_row = next(iter(cell.values()))
        lines.append(
            f"| {frac:.0%} | {any_row['n_train']} / {any_row['n_test']} | "
            + " | ".join(
                f"{cell[(lr, ft)]['shape_acc']:.1%}"
                + (f" ({cell[(lr, ft)]['shape_acc_per_corner']:.1%})" if DECODE == "edge" else "")
                for lr in ("MLP", "SVM")
                for ft in ("ForcePose", "ShapeCon")
            )
            + " |"
        )
    lines += [
        "",
        f"Thesis: ForcePose {THESIS['ForcePose']}; ShapeCon {THESIS['ShapeCon']}.",
        "",
        "![learning curve](learning_curve.png)",
        "",
        "## Train on one polygon type, test on each (Figures 3.12, 3.13), MLP, shape-level accuracy",
        "",
        "Each type's shapes are split in two at random (seeded); the MLP trains on one half of a type and is "
        "tested on the remaining polygons: the other half of the same type (the diagonal) and every shape "
        "of each other type.",
        "",
    ]
    for feats in ("ForcePose", "ShapeCon"):
        types, matrix = matrices[feats]
        lines += [
            f"**{feats}** (rows: corners of the training shapes, columns: of the test shapes)",
            "",
            "| train \\ test | " + " | ".join(map(str, types)) + " |",
            "| --- |" + " --- |" * len(types),
        ]
        for i, k in enumerate(types):
            lines.append(
                f"| {k} | " + " | ".join("n/a" if np.isnan(v) else f"{v:.2f}" for v in matrix[i]) + " |"
            )
        lines.append("")
    lines += [
        "![type matrix](type_matrix.png)",
        "",
        "## The learning space (Figures 3.7-3.9)",
        "",
        "![learning space](learning_space.png)",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    (out / "results.json").write_text(
        json.dumps(
            {
                "learning_curve": curve,
                "type_matrix": {
                    k: {"types": v[0], "matrix": [[None if np.isnan(x) else x for x in row] for row in v[1]]}
                    for k, v in matrices.items()
                },
                "seed": seed,
                "split_seed": seed if split_seed is None else split_seed,
                "data": {
                    "shapes": len(shapes),
                    "lever_ups": n_cases,
                    "corner_labels": int(sum(s.labels.size for s in shapes)),
                    "support_rate": float(np.mean(np.concatenate([s.labels.ravel() for s in shapes]))),
                    "seconds": seconds,
                },
                "protocol": {
                    "fractions": fractions,
                    "mlp_epochs": mlp["max_iter"],
                    "mlp": {k: list(v) if isinstance(v, tuple) else v for k, v in mlp.items()},
                    "svm_c": SVM_C,
                    "svm_max_rows": SVM_MAX_ROWS,
                    "scaling": SCALING,
                    "mirror": MIRROR,
                    "decode": DECODE,
                    "lift": recorded_lift(data),
                },
                "thesis": THESIS,
            },
            indent=1,
        )
    )
    return path
