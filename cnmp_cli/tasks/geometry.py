"""What the synthetic and the robot tasks share: the rooms of §7.2 (two walls,
the top-down mask, the heuristic path between them) and the clearance of a path to an obstacle.

Shapes: N path points; a room is (6,) = (x_a, w_a, h_a, x_b, w_b, h_b), wall a on the floor, b on the
ceiling of the unit square.
"""

from __future__ import annotations

import numpy as np

from cnmp_cli.motion import min_jerk

ROOM_MARGIN = 0.06  # how far the heuristic path keeps from a wall's side
ROOM_CLEARANCE = 0.02  # a drawn path is kept only if it clears both walls by this much


def circle_clearance(xy: np.ndarray, center: tuple[float, float], radius: float) -> float:
    """Smallest distance of a path ``xy`` (N, 2) to a circle's edge; negative inside it."""
    return float(np.min(np.hypot(xy[:, 0] - center[0], xy[:, 1] - center[1])) - radius)


def room_gap(room) -> float:
    """The free length along the path between the two walls of ``room`` (6,) (negative: they overlap)."""
    return abs(room[0] - room[3]) - (room[1] + room[4]) / 2


def room_walls(room) -> list[tuple[float, float, float, float]]:
    """(x_min, x_max, y_min, y_max) of the floor wall and the ceiling wall of ``room`` (6,)."""
    xa, wa, ha, xb, wb, hb = room
    return [(xa - wa / 2, xa + wa / 2, 0.0, ha), (xb - wb / 2, xb + wb / 2, 1.0 - hb, 1.0)]


def room_clearance(xy: np.ndarray, room) -> float:
    """Smallest distance of a path ``xy`` (N, 2) to a wall of ``room`` (6,); negative inside one."""
    dists = []
    for x0, x1, y0, y1 in room_walls(room):
        dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0.0)
        inside = (dx == 0) & (dy == 0)
        depth = np.minimum.reduce([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]])
        dists.append(np.where(inside, -depth, np.hypot(dx, dy)))
    return float(np.min(dists))


def room_mask(room, size: int) -> np.ndarray:
    """The top-down mask (size, size) uint8 of ``room``: 255 on walls; row 0 is y = 1 (image convention)."""
    centers = (np.arange(size) + 0.5) / size
    xs, ys = np.meshgrid(centers, centers[::-1])
    mask = np.zeros((size, size), dtype=bool)
    for x0, x1, y0, y1 in room_walls(room):
        mask |= (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
    return (mask * 255).astype(np.uint8)


WALL_X = (0.25, 0.75)  # where a random room's walls stand (centres) ...
WALL_WIDTH = (0.08, 0.2)  # ... how wide ...
WALL_HEIGHT = (0.25, 0.55)  # ... and how high they are ...
WALL_GAP = 0.2  # ... and the least free length between them


def draw_room(rng: np.random.Generator, gap: float = WALL_GAP) -> np.ndarray:
    """A random room (6,): two walls 0.08-0.2 wide and 0.25-0.55 high, at least ``gap`` apart (free
    length along the path) to pass between."""
    while True:
        wa, wb = rng.uniform(*WALL_WIDTH, size=2)
        ha, hb = rng.uniform(*WALL_HEIGHT, size=2)
        xa, xb = rng.uniform(*WALL_X, size=2)
        room = np.array([xa, wa, ha, xb, wb, hb])
        if room_gap(room) >= gap:
            return room


def room_path(room, y_start: float, y_end: float, phase: np.ndarray) -> np.ndarray:
    """The heuristic path (N, 2) across ``room`` from (0, y_start) to (1, y_end) at x = ``phase`` (N,):
    level through the gap beside each wall, minimum-jerk between the levels."""
    xa, wa, ha, xb, wb, hb = room
    knots_x, knots_y = [0.0], [y_start]
    for xc, w, y_pass in sorted([(xa, wa, (ha + 1.0) / 2), (xb, wb, (1.0 - hb) / 2)]):
        knots_x += [xc - w / 2 - ROOM_MARGIN, xc + w / 2 + ROOM_MARGIN]
        knots_y += [y_pass, y_pass]
    knots_x, knots_y = np.array(knots_x + [1.0]), np.array(knots_y + [y_end])
    segment = np.clip(np.searchsorted(knots_x, phase, side="right") - 1, 0, len(knots_x) - 2)
    x0, x1 = knots_x[segment], knots_x[segment + 1]
    y0, y1 = knots_y[segment], knots_y[segment + 1]
    return np.stack([phase, y0 + (y1 - y0) * min_jerk((phase - x0) / (x1 - x0))], axis=1)


def draw_room_scene(rng: np.random.Generator, phase: np.ndarray, room=None, gap: float = WALL_GAP) -> dict:
    """A scene {room (6,), y_start, y_end} whose heuristic path at ``phase`` clears both walls; a random
    room (walls at least ``gap`` apart) unless ``room`` is given (then a random path across it)."""
    while True:
        drawn = draw_room(rng, gap) if room is None else np.asarray(room, dtype=float)
        y_start, y_end = rng.uniform(0.1, 0.9, size=2)
        if room_clearance(room_path(drawn, y_start, y_end, phase), drawn) >= ROOM_CLEARANCE:
            return {"room": drawn.tolist(), "y_start": float(y_start), "y_end": float(y_end)}
