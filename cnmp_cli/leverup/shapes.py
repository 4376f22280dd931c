"""Random flat shapes, their force points, and the quasi-static rule their lever-ups follow (§3.1.4)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cnmp_cli.leverup.features import shape_context

RADIUS = 0.2  # m, the circle the corners are picked on (before scaling)
POINTS_PER_EDGE = 5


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
