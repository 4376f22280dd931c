"""The task registry and the thesis's synthetic tasks (obstacle2d §7.1, tanh-blend §7.6, rooms §7.2).

A task knows its channels and makes one demonstration from a seeded generator. PyBullet tasks register
here in the same way, so ``cnmp record`` and the plots treat every task alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from cnmp_cli.data.format import Channel, Demo
from cnmp_cli.errors import CnmpError


class Task:
    """A demonstration generator. Subclasses set the class attributes and implement ``make_demo``."""

    name: ClassVar[str]
    description: ClassVar[str]
    channels: ClassVar[list[Channel]]
    default_n_demos: ClassVar[int]
    default_n_valid: ClassVar[int]
    default_steps: ClassVar[int | None]  # None: the generator sets each demo's length itself

    def __init__(self, **kwargs) -> None:
        unknown = set(kwargs) - set(self.arguments())
        if unknown:
            raise CnmpError(
                f"task {self.name}: unknown argument {sorted(unknown)[0]!r}, "
                f"expected one of {', '.join(self.arguments()) or 'none'}"
            )
        self.kwargs = kwargs

    @classmethod
    def arguments(cls) -> dict:
        """The generator's keyword arguments and their defaults."""
        return {}

    def make_demo(self, index: int, n_train: int, steps: int, rng: np.random.Generator, split: str) -> Demo:
        """Demo number ``index`` (training demos come first, then validation demos)."""
        raise NotImplementedError

    def draw(self, ax, demo: Demo | None = None) -> None:
        """Draw the task's scene (obstacles, room) on an x-y axis; nothing by default."""

    def close(self) -> None:
        """Release whatever the generator holds (a simulator); nothing by default."""

    def start_render(self) -> None:
        """Capture the next demo for ``save_render`` (simulated tasks only)."""
        raise CnmpError(f"task {self.name}: --render needs a simulated (ur10-*) task")

    def save_render(self, path: Path) -> Path:
        raise NotImplementedError


TASKS: dict[str, type[Task]] = {}


def register(cls: type[Task]) -> type[Task]:
    TASKS[cls.name] = cls
    return cls


def task_names() -> list[str]:
    """Every registered task, the PyBullet ones included."""
    import cnmp_cli.sim.tasks  # noqa: F401  (registers the robot tasks)

    return sorted(TASKS)


def get_task(name: str, **kwargs) -> Task:
    """The registered task ``name``, built with the generator arguments ``kwargs``."""
    if name not in task_names():
        raise CnmpError(f"unknown task {name!r}, expected one of {', '.join(sorted(TASKS))}")
    return TASKS[name](**kwargs)


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10s^3 - 15s^4 + 6s^5 on s in [0, 1]: zero velocity, acceleration at the ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


@register
class Obstacle2D(Task):
    """§7.1: from (0, y0) to (1, y0), passing above or below a round obstacle at t = 0.5.

    Demos starting at y0 in ``UPPER`` pass above, those starting in ``LOWER`` pass below; which side is
    never given to the model. The thesis's conditions (t=0.2, x=0.2, y=-0.37) and (t=1, x=1, y=0.13)
    each lie among the demos of one mode.
    """

    name = "obstacle2d"
    description = "2D obstacle avoidance with two modes (thesis §7.1)"
    channels = [Channel("x", 1, "motor"), Channel("y", 1, "motor")]
    default_n_demos = 6
    default_n_valid = 4
    default_steps = 300

    CENTER = (0.5, 0.0)
    RADIUS = 0.3
    PASS_Y = 0.45
    BUMP_WIDTH = 0.3
    LOWER = (-0.4, -0.05)
    UPPER = (0.05, 0.4)
    DURATION_S = 3.0

    def make_demo(self, index, n_train, steps, rng, split):
        if split == "train":
            side = index % 2  # alternate modes: 0 below, 1 above
            n_side = (n_train + 1 - side) // 2
            frac = (index // 2) / max(n_side - 1, 1)
            low, high = self.UPPER if side else self.LOWER
            y0 = low + frac * (high - low) + rng.uniform(-0.02, 0.02)
        else:
            side = int(rng.integers(2))
            y0 = rng.uniform(*(self.UPPER if side else self.LOWER))
        phase = np.linspace(0.0, 1.0, steps)
        bump = np.exp(-(((phase - 0.5) / self.BUMP_WIDTH) ** 2))
        y = y0 * (1 - bump) + (1 if side else -1) * self.PASS_Y * bump
        return Demo("", phase * self.DURATION_S, {"x": phase[:, None], "y": y[:, None]})

    @classmethod
    def clearance(cls, xy: np.ndarray) -> float:
        """Smallest distance of a path ``xy`` (N, 2) to the obstacle's edge; negative inside it."""
        return float(np.min(np.hypot(xy[:, 0] - cls.CENTER[0], xy[:, 1] - cls.CENTER[1])) - cls.RADIUS)

    def draw(self, ax, demo=None):
        import matplotlib.patches as patches

        ax.add_patch(patches.Circle(self.CENTER, self.RADIUS, color="tab:red", alpha=0.35, lw=0))


@register
class TanhBlend(Task):
    """§7.6: two demos, y = tanh(k(2t-1)) and y = -tanh(k(2t-1)); (t=0, y=1) and (t=1, y=1) each match one."""

    name = "tanh-blend"
    description = "two opposite tanh primitives to blend with locally weighted CNMP (thesis §7.6)"
    channels = [Channel("y", 1, "motor")]
    default_n_demos = 2
    default_n_valid = 0
    default_steps = 200
    DURATION_S = 2.0

    @classmethod
    def arguments(cls):
        return {"k": 4.0}

    def make_demo(self, index, n_train, steps, rng, split):
        k = float(self.kwargs.get("k", 4.0))
        phase = np.linspace(0.0, 1.0, steps)
        sign = 1.0 if index % 2 == 0 else -1.0
        return Demo("", phase * self.DURATION_S, {"y": (sign * np.tanh(k * (2 * phase - 1)))[:, None]})


@register
class Rooms(Task):
    """§7.2: a unit room seen top-down as an image mask, two walls of random size attached to the floor
    and the ceiling; a heuristic path from the left to the right wall that passes between them."""

    name = "rooms"
    description = "top-down image rooms with two obstacles, for the convolutional CNMP (thesis §7.2)"
    IMAGE = 32
    channels = [
        Channel("x", 1, "motor"),
        Channel("y", 1, "motor"),
        Channel("image", IMAGE * IMAGE, "image", (IMAGE, IMAGE)),
    ]
    default_n_demos = 1000
    default_n_valid = 50
    default_steps = 100
    DURATION_S = 2.0
    MARGIN = 0.06

    @staticmethod
    def walls(params: np.ndarray) -> list[tuple[float, float, float, float]]:
        """(x_min, x_max, y_min, y_max) of the floor wall and the ceiling wall."""
        xa, wa, ha, xb, wb, hb = params
        return [(xa - wa / 2, xa + wa / 2, 0.0, ha), (xb - wb / 2, xb + wb / 2, 1.0 - hb, 1.0)]

    @classmethod
    def clearance(cls, xy: np.ndarray, room: np.ndarray) -> float:
        """Smallest distance of a path ``xy`` (N, 2) to a wall of ``room`` (6,); negative inside one."""
        dists = []
        for x0, x1, y0, y1 in cls.walls(room):
            dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0.0)
            dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0.0)
            inside = (dx == 0) & (dy == 0)
            depth = np.minimum.reduce([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]])
            dists.append(np.where(inside, -depth, np.hypot(dx, dy)))
        return float(np.min(dists))

    @classmethod
    def render(cls, room: np.ndarray) -> np.ndarray:
        """The top-down mask (IMAGE, IMAGE) uint8: 255 on walls; row 0 is y = 1 (image convention)."""
        centers = (np.arange(cls.IMAGE) + 0.5) / cls.IMAGE
        xs, ys = np.meshgrid(centers, centers[::-1])
        mask = np.zeros((cls.IMAGE, cls.IMAGE), dtype=bool)
        for x0, x1, y0, y1 in cls.walls(room):
            mask |= (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
        return (mask * 255).astype(np.uint8)

    @classmethod
    def room_and_path(
        cls, rng: np.random.Generator, phase: np.ndarray, room: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """A random room (6,) and a heuristic path (N, 2) across it at ``phase`` (N,), clear of both walls;
        with ``room`` given, a random path across that room."""
        given = room
        while True:
            if given is None:
                wa, wb = rng.uniform(0.08, 0.2, size=2)
                ha, hb = rng.uniform(0.25, 0.55, size=2)
                xa, xb = rng.uniform(0.25, 0.75, size=2)
                if abs(xa - xb) < (wa + wb) / 2 + 0.2:
                    continue
                room = np.array([xa, wa, ha, xb, wb, hb])
            xa, wa, ha, xb, wb, hb = room
            y_start, y_end = rng.uniform(0.1, 0.9, size=2)
            knots_x, knots_y = [0.0], [y_start]
            for xc, w, y_pass in sorted([(xa, wa, (ha + 1.0) / 2), (xb, wb, (1.0 - hb) / 2)]):
                knots_x += [xc - w / 2 - cls.MARGIN, xc + w / 2 + cls.MARGIN]
                knots_y += [y_pass, y_pass]
            knots_x, knots_y = np.array(knots_x + [1.0]), np.array(knots_y + [y_end])
            segment = np.clip(np.searchsorted(knots_x, phase, side="right") - 1, 0, len(knots_x) - 2)
            x0, x1 = knots_x[segment], knots_x[segment + 1]
            y0, y1 = knots_y[segment], knots_y[segment + 1]
            xy = np.stack([phase, y0 + (y1 - y0) * min_jerk((phase - x0) / (x1 - x0))], axis=1)
            if cls.clearance(xy, room) >= 0.02:
                return room, xy

    def make_demo(self, index, n_train, steps, rng, split):
        phase = np.linspace(0.0, 1.0, steps)
        room, xy = self.room_and_path(rng, phase)
        image = np.repeat(self.render(room)[None], steps, axis=0)
        return Demo("", phase * self.DURATION_S, {"x": xy[:, :1], "y": xy[:, 1:], "image": image})

    def draw(self, ax, demo=None):
        if demo is not None:
            ax.imshow(demo.obs["image"][0], extent=(0, 1, 0, 1), cmap="Reds", alpha=0.5, vmin=0, vmax=255)
