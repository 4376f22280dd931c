"""``RobotTask``: what the thesis's robot tasks on the simulated UR10 share (``pick_place``, §7.4;
``containers``, §7.5; ``visual``, §7.3).

A task says what its scenes hold (``draw_scene`` for demos, ``episode_scene`` for ``execute``, ``build``
to put one in the world), where the object must end and how its scripted expert moves; the environment
(``cnmp_cli.sim.env.RobotEnv``) runs both the expert and the CNMP. A demo is kept only if the simulation
shows the task achieved; otherwise the expert retries with a new draw.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from cnmp_cli.data.format import SM_ROLES, Channel, Demo
from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.env import READERS, Layout, RobotEnv
from cnmp_cli.sim.expert import Recording
from cnmp_cli.sim.world import World
from cnmp_cli.tasks.base import Task


class RobotTask(Task):
    """A task in the PyBullet world; its environment is made on first use and reused."""

    simulated = True
    max_retries: ClassVar[int] = 5
    # what the actuators can reach: a predicted closure beyond [0, 1] is tracked as its nearest bound
    ACTUATOR_LIMITS: ClassVar[dict[str, tuple[float, float]]] = {"gripper": (0.0, 1.0)}
    start_settle_steps: ClassVar[int] = 0  # physics steps the arm rests at its start before execution
    scene_keys: ClassVar[tuple[str, ...]] = ()  # what ``execute --arg KEY=VALUE`` may set

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._env: RobotEnv | None = None

    @property
    def env(self) -> RobotEnv:
        if self._env is None:
            self._env = RobotEnv(self)
        return self._env

    @property
    def readers(self) -> dict:
        """The channel table: each SM channel -> what reads it (recording and ``observe`` alike)."""
        return {c.name: READERS[c.name] for c in self.channels if c.role in SM_ROLES}

    @property
    def image_channel(self) -> Channel | None:
        return next((c for c in self.channels if c.role == "image"), None)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None

    # --- what each task defines --------------------------------------------------------------------------
    def draw_scene(
        self, index: int, split: str, rng: np.random.Generator, n_train: int, seed: int, n_valid: int = 0
    ) -> dict:
        """The scene of demo ``index`` (a JSON-able dict)."""
        raise NotImplementedError

    def episode_scene(self, rng: np.random.Generator, params: np.ndarray | None, args: dict) -> dict:
        """A scene for ``execute``: ``args`` (KEY=VALUE from the command line) and ``params`` where given,
        drawn from ``rng`` where not."""
        raise NotImplementedError

    def build(self, world: World, scene: dict) -> Layout:
        """Put ``scene`` into the (cleared) world, the arm at the demos' start."""
        raise NotImplementedError

    def expert(self, env: RobotEnv, scene: dict, rec: Recording) -> bool:
        """Run the scripted expert once in the built scene, recording; False if it lost the object."""
        raise NotImplementedError

    def target(self, world: World, layout: Layout) -> np.ndarray:
        """Where the object must end now, (x, y)."""
        return layout.target

    def camera(self, world: World, layout: Layout) -> np.ndarray:
        raise CnmpError(f"task {self.name} has no camera")

    # --- shared ------------------------------------------------------------------------------------------
    def params(self, scene: dict) -> np.ndarray | None:
        """gamma (P,) of a scene: its values of the param channels, in order."""
        names = [c.name for c in self.channels if c.role == "param"]
        return np.array([scene[n] for n in names], dtype=np.float32) if names else None

    def check_args(self, args: dict) -> None:
        unknown = sorted(set(args) - set(self.scene_keys))
        if unknown:
            raise CnmpError(
                f"--arg {unknown[0]}: task {self.name} takes no such scene argument, "
                f"expected one of {', '.join(self.scene_keys) or 'none'}"
            )

    def run_expert(self, scene: dict) -> tuple[bool, Recording]:
        """The scripted expert once in ``scene``: whether it achieved the task (judged from the simulation
        state: placed, upright, nothing watched touched) and what it recorded."""
        env = self.env
        env.reset(scene)
        rec = Recording(
            env.observe,
            watch=[b.id for b in env.layout.watch],
            hooks=[lambda world, tick: env.capture(tick)] if env.frames is not None else [],
        )
        self.attempts += 1
        achieved = bool(self.expert(env, scene, rec) and env.outcome(touched=rec.touched)["success"])
        self.successes += achieved
        return achieved, rec

    def make_demo(self, index, split, rng, *, n_train, steps, seed, n_valid=0):
        env = self.env
        for _ in range(self.max_retries):
            scene = self.draw_scene(index, split, rng, n_train, seed, n_valid)
            achieved, rec = self.run_expert(scene)
            if achieved:
                return self.demo(rec, scene)
            if env.frames is not None:
                env.frames.clear()
        raise CnmpError(
            f"task {self.name}: the scripted expert failed {self.max_retries} times on demo {index}"
        )

    def demo(self, rec: Recording, scene: dict, image: np.ndarray | None = None) -> Demo:
        """The recorded demo: every SM channel as read at each tick, the image channel, gamma, actions."""
        obs = {name: rec.channel(name).astype(np.float32) for name in self.readers}
        if image is not None:
            obs[self.image_channel.name] = image
        return Demo(
            "",
            np.asarray(rec.t),
            obs,
            params=self.params(scene),
            actions=np.asarray(rec.actions, dtype=np.float32),
            scene=scene,
        )
