"""The synthetic tasks: the thesis's obstacle2d (§7.1), tanh-blend (§7.6) and rooms (§7.2), and modes (four
shapes from one start, for the experts of ``model.experts``)."""

from __future__ import annotations

import numpy as np

from cnmp_cli.data.format import Channel, Demo
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.base import Task


class Obstacle2D(Task):
    """§7.1: from (0, y0) to (1, y0), passing above or below a round obstacle at t = 0.5.

    Demos starting at y0 in ``UPPER`` pass above, those starting in ``LOWER`` pass below; which side is
    never given to the model (the scene records it). The thesis's conditions (t=0.2, x=0.2, y=-0.37) and
    (t=1, x=1, y=0.13) each lie among the demos of one mode.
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

    def make_demo(self, index, split, rng, *, n_train, steps, seed, n_valid=0):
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
        scene = {"side": "above" if side else "below", "y0": float(y0)}
        return Demo("", phase * self.DURATION_S, {"x": phase[:, None], "y": y[:, None]}, scene=scene)

    @classmethod
    def clearance(cls, xy: np.ndarray) -> float:
        """Smallest distance of a path ``xy`` (N, 2) to the obstacle's edge; negative inside it."""
        return geometry.circle_clearance(xy, cls.CENTER, cls.RADIUS)

    def draw(self, ax, scene=None):
        import matplotlib.patches as patches

        ax.add_patch(patches.Circle(self.CENTER, self.RADIUS, color="tab:red", alpha=0.35, lw=0))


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

    def make_demo(self, index, split, rng, *, n_train, steps, seed, n_valid=0):
        k = float(self.arg("k"))
        phase = np.linspace(0.0, 1.0, steps)
        sign = 1.0 if index % 2 == 0 else -1.0
        y = (sign * np.tanh(k * (2 * phase - 1)))[:, None]
        return Demo("", phase * self.DURATION_S, {"y": y}, scene={"sign": sign, "k": k})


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

    def make_demo(self, index, split, rng, *, n_train, steps, seed, n_valid=0):
        phase = np.linspace(0.0, 1.0, steps)
        scene = geometry.draw_room_scene(rng, phase)
        xy = geometry.room_path(scene["room"], scene["y_start"], scene["y_end"], phase)
        image = np.repeat(geometry.room_mask(scene["room"], self.IMAGE)[None], steps, axis=0)
        return Demo(
            "", phase * self.DURATION_S, {"x": xy[:, :1], "y": xy[:, 1:], "image": image}, scene=scene
        )

    def draw(self, ax, scene=None):
        if scene and "room" in scene:
            mask = geometry.room_mask(scene["room"], 4 * self.IMAGE)
            ax.imshow(mask, extent=(0, 1, 0, 1), cmap="Reds", alpha=0.5, vmin=0, vmax=255)


class Modes(Task):
    """Four modes of different shapes from one start: y = 0 until t = 0.25, then, with u the phase after
    it scaled to [0, 1] and a demo's amplitude a in [0.85, 1.15], y = a 0.8 sin(pi u), -a 0.8 sin(pi u),
    a 0.8 sin(2 pi u) or -a 0.8 sin(2 pi u) (as CNEP's four sines, Yildirim & Ugur 2024). An observation
    after the start names the mode where the four are apart; a one-Gaussian CNMP averages them near where
    they meet, K experts need not."""

    name = "modes"
    description = "four trajectory shapes from one start, for the experts of model.experts=K"
    channels = [Channel("y", 1, "motor")]
    default_n_demos = 24
    default_n_valid = 8
    default_steps = 100
    DURATION_S = 2.0
    START = 0.25  # the modes part at this phase
    AMPLITUDE = 0.8
    JITTER = 0.15
    MODES = 4

    @classmethod
    def shape(cls, mode: int, phase: np.ndarray, amplitude: float = 1.0) -> np.ndarray:
        """Mode ``mode``'s y (m,) at ``phase`` (m,) for a demo of ``amplitude``."""
        u = np.clip((phase - cls.START) / (1 - cls.START), 0.0, 1.0)
        cycles, sign = (1, 2)[mode // 2], (1, -1)[mode % 2]
        return sign * amplitude * cls.AMPLITUDE * np.sin(cycles * np.pi * u)

    @classmethod
    def separation(cls, phase: np.ndarray) -> np.ndarray:
        """The smallest gap (m,) between two modes' nominal y at ``phase`` (m,): where it is wide, one
        observation names the mode."""
        ys = np.stack([cls.shape(k, np.asarray(phase, dtype=float)) for k in range(cls.MODES)])
        gaps = np.abs(ys[:, None] - ys[None])  # (K, K, m)
        return np.where(np.eye(cls.MODES, dtype=bool)[..., None], np.inf, gaps).min(axis=(0, 1))

    def make_demo(self, index, split, rng, *, n_train, steps, seed, n_valid=0):
        mode = index % self.MODES if split == "train" else int(rng.integers(self.MODES))
        amplitude = float(rng.uniform(1 - self.JITTER, 1 + self.JITTER))
        phase = np.linspace(0.0, 1.0, steps)
        y = self.shape(mode, phase, amplitude)[:, None]
        return Demo("", phase * self.DURATION_S, {"y": y}, scene={"mode": mode, "amplitude": amplitude})
