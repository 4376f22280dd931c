"""The two feature sets of a corner (Table 3.1): its shape context, and the force point in its frame."""

from __future__ import annotations

import math

import numpy as np

RINGS, WEDGES = 10, 20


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
