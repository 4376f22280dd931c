"""The experiments' metrics, each pinned by a test on a hand-made case. Paths are (N, 2) x, y."""

from __future__ import annotations

import numpy as np

from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.synthetic import Obstacle2D


def avoids_obstacle(xy: np.ndarray) -> bool:
    """Whether a path (N, 2) stays outside the §7.1 obstacle (a point on or inside its edge collides)."""
    return Obstacle2D.clearance(xy) > 0


def distance_to_nearest_demo(xy: np.ndarray, demos: list[np.ndarray]) -> float:
    """Mean pointwise distance of a path (N, D) to the closest of ``demos`` (each (N, D), same phases)."""
    return float(min(np.linalg.norm(xy - d, axis=1).mean() for d in demos))


def avoids_walls(xy: np.ndarray, room) -> bool:
    """Whether a path (N, 2) stays out of both walls of ``room`` (6,)."""
    return geometry.room_clearance(xy, room) > 0


def joint_errors_deg(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean absolute error per joint in degrees, (J,), of joint trajectories (N, J) in radians."""
    return np.degrees(np.abs(np.asarray(predicted) - np.asarray(truth)).mean(axis=0))
