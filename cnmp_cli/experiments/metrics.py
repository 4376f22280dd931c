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


SWITCH_WINDOW = 0.35  # "near t = 0" is t <= 0.35, "near t = 1" is t >= 0.65
SWITCH_TOLERANCE = 0.1  # the largest |mean - primitive| in a window for the mean to follow that primitive
CONDITION_TOLERANCE = 0.05  # the largest |mean - condition| at a condition's t for it to be met


def switches_primitives(
    mean: np.ndarray, t: np.ndarray, primitives: list[np.ndarray], conditions: list[tuple[float, float]]
) -> dict:
    """§7.6's criterion for a blended mean (T,) at phases ``t`` (T,): it meets every condition (t_c, y_c)
    within ``CONDITION_TOLERANCE``, follows one of ``primitives`` (each (T,)) near t = 0 and another one
    near t = 1, each within ``SWITCH_TOLERANCE`` over its window. Returns the verdict and its parts."""
    mean = np.asarray(mean, dtype=float)
    windows = {"start": t <= SWITCH_WINDOW, "end": t >= 1.0 - SWITCH_WINDOW}
    deviation = {
        k: [float(np.max(np.abs(mean[w] - np.asarray(p)[w]))) for p in primitives] for k, w in windows.items()
    }
    followed = {k: int(np.argmin(d)) for k, d in deviation.items()}
    follows = all(deviation[k][followed[k]] <= SWITCH_TOLERANCE for k in windows)
    condition_errors = [abs(float(np.interp(tc, t, mean)) - yc) for tc, yc in conditions]
    meets = max(condition_errors) <= CONDITION_TOLERANCE
    return {
        "switches": bool(meets and follows and followed["start"] != followed["end"]),
        "meets_conditions": bool(meets),
        "condition_errors": condition_errors,
        "start_primitive": followed["start"],
        "end_primitive": followed["end"],
        "start_deviation": deviation["start"][followed["start"]],
        "end_deviation": deviation["end"][followed["end"]],
    }
