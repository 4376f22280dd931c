"""The thesis's robot tasks on the simulated UR10: pick-and-place over a wall (§7.4), containers sorted by
shape and weight (§7.5) and visual obstacle avoidance (§7.3).

A task says what its scenes hold (``draw_scene`` for demos, ``episode_scene`` for ``execute``, ``build``
to put one in the world), where the object must end and how its scripted expert moves; the environment
(``cnmp_cli.sim.env.RobotEnv``) runs both the expert and the CNMP. A demo is kept only if the simulation
shows the task achieved; otherwise the expert retries with a new draw.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import ClassVar

import numpy as np

from cnmp_cli.data.format import SM_ROLES, Channel, Demo
from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.env import READERS, Layout, RobotEnv
from cnmp_cli.sim.expert import Recording, move, move_through, settle
from cnmp_cli.sim.world import FINGER_OPEN, TABLE_TOP, World
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.base import Task

SCENE_STREAM = 7919  # ur10-visual draws shared scenes from (seed, SCENE_STREAM, split, scene), not (seed, i)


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


class PickPlace(RobotTask):
    """§7.4: pick an object of height level h_o and carry it in an arc over a wall of height level h_w.

    Object height 0.04 + 0.02 h_o m (a 5 cm square box), wall height 0.05 h_w m; gamma = (h_o, h_w).
    SM: the six joint angles, the gripper closure command and the two measured finger positions.
    """

    name = "ur10-pick-place"
    description = "UR10 pick-and-place over a wall, heights as task parameters (thesis §7.4)"
    channels = [
        Channel("joints", 6, "motor"),
        Channel("gripper", 1, "motor"),
        Channel("fingers", 2, "sensor"),
        Channel("h_o", 1, "param"),
        Channel("h_w", 1, "param"),
    ]
    default_n_demos = 8
    default_n_valid = 1
    default_steps = None  # set by the expert's timing
    scene_keys = ("h_o", "h_w")
    PICK = np.array([0.62, 0.32])
    PLACE = np.array([0.62, -0.32])
    WALL = (0.04, 0.5)  # thickness along y, length along x (m)
    TRAIN_SETTINGS = [[o, w] for o in (2, 6) for w in (2, 4, 6, 8)]
    VALID_SETTINGS = [[4, 5]]

    @classmethod
    def arguments(cls):
        return {"settings": cls.TRAIN_SETTINGS, "valid_settings": cls.VALID_SETTINGS, "test_settings": []}

    @staticmethod
    def object_height(h_o: float) -> float:
        return 0.04 + 0.02 * h_o

    @staticmethod
    def wall_height(h_w: float) -> float:
        return 0.05 * h_w

    def draw_scene(self, index, split, rng, n_train, seed, n_valid=0):
        """Training, validation and test demos cycle through their settings (``settings``,
        ``valid_settings``, ``test_settings``); with no ``test_settings``, a test demo's is drawn uniformly
        inside the training settings' range (to 0.01)."""
        if split == "test" and self.arg("test_settings"):
            tests = self.arg("test_settings")
            h_o, h_w = tests[(index - n_train - n_valid) % len(tests)]
            return {"h_o": float(h_o), "h_w": float(h_w)}
        if split == "test":
            grid = np.asarray(self.arg("settings"), dtype=float)
            h_o, h_w = np.round(rng.uniform(grid.min(axis=0), grid.max(axis=0)), 2)
            return {"h_o": float(h_o), "h_w": float(h_w)}
        settings = self.arg("settings" if split == "train" else "valid_settings")
        h_o, h_w = settings[(index if split == "train" else index - n_train) % len(settings)]
        return {"h_o": float(h_o), "h_w": float(h_w)}

    def episode_scene(self, rng, params, args):
        self.check_args(args)
        if params is not None:
            scene, option = {"h_o": params[0], "h_w": params[1]}, "--params"
        elif set(args) != {"h_o", "h_w"}:
            raise CnmpError("ur10-pick-place needs --params h_o=...,h_w=...")
        else:
            scene, option = dict(args), "--arg"
        for key, value in scene.items():  # levels: the object is 4 + 2 h_o cm tall, the wall 5 h_w cm
            try:
                scene[key] = float(value)
            except (TypeError, ValueError):
                scene[key] = float("nan")
            if not np.isfinite(scene[key]) or scene[key] < 0:
                raise CnmpError(f"{option} {key}={value}: expected a height level >= 0 (a finite number)")
        return scene

    def build(self, world, scene):
        height, wall_h = self.object_height(scene["h_o"]), self.wall_height(scene["h_w"])
        wall = world.add_box(
            (self.WALL[1], self.WALL[0], wall_h),
            0.0,
            (self.PICK[0], 0.0, TABLE_TOP + wall_h / 2),
            color=(0.55, 0.55, 0.6, 1),
        )
        obj = world.add_box(
            (0.05, 0.05, height), 0.3, (*self.PICK, TABLE_TOP + height / 2), color=(0.1, 0.6, 0.2, 1)
        )
        world.step(20)
        return Layout(obj, self.PLACE.copy(), watch=[wall], params=self.params(scene), scene=scene)

    def expert(self, env, scene, rec):
        w, obj = env.world, env.layout.obj
        height, wall_h = self.object_height(scene["h_o"]), self.wall_height(scene["h_w"])
        grasp_z = TABLE_TOP + height - 0.025  # fingertips around the top 4 cm of the object
        carry_z = TABLE_TOP + wall_h + 0.06 + (grasp_z - TABLE_TOP)  # object bottom 6 cm above the wall
        lift_z = grasp_z + 0.08
        settle(w, rec, 0.3)
        q_above = w.ik([*self.PICK, lift_z])
        move(w, q_above, rec, 1.6)
        move(w, w.ik([*self.PICK, grasp_z], rest=q_above), rec, 1.0)
        move(w, w.q_command.copy(), rec, 0.6, fingers=0.0, hold_for=obj)
        if w.held is not obj:
            return False
        # an arc over the wall: lift, apex above the wall, down to above the place position
        arc = []
        for s in np.linspace(0, 1, 25):
            xy = self.PICK + (self.PLACE - self.PICK) * s
            z = lift_z + (carry_z - lift_z) * math.sin(math.pi * s) if carry_z > lift_z else lift_z
            arc.append(w.ik([*xy, z], rest=arc[-1] if arc else q_above))
        move_through(w, np.array(arc[1:]), rec, duration=2.6)
        q_place = w.ik([*self.PLACE, grasp_z + 0.004], rest=arc[-1])
        move(w, q_place, rec, 1.0)
        w.release()
        move(w, q_place, rec, 0.5, fingers=FINGER_OPEN)
        move(w, arc[-1], rec, 1.0)
        settle(w, rec, 0.3)
        return True


class Containers(RobotTask):
    """§7.5: a cube or a cylinder, light or heavy, picked at the table centre and placed at one of four
    targets chosen by (shape, weight category). Neither is given to the model: the fingers close to a
    different width on each shape and the F/T sensor feels the weight.

    SM: gripper position (3), gripper closure command (1), measured aperture between the fingers (1), F/T (6).
    The aperture (the sum of the two finger positions, what a parallel gripper reports) and not each
    finger: a grasp a few mm off-centre changes the fingers' split, not the width of what they hold.
    """

    name = "ur10-containers"
    description = "UR10 sorts containers by shape and weight, sensed through fingers and F/T (thesis §7.5)"
    channels = [
        Channel("tcp", 3, "motor"),
        Channel("gripper", 1, "motor"),
        Channel("aperture", 1, "sensor"),
        Channel("wrench", 6, "sensor"),
    ]
    default_n_demos = 20
    default_n_valid = 4
    default_steps = None
    scene_keys = ("shape", "mass")
    SHAPES = ("cube", "cylinder")
    CENTER = np.array([0.7, 0.0])
    TARGETS = {
        ("cube", "light"): (0.5, 0.4),
        ("cube", "heavy"): (0.5, -0.4),
        ("cylinder", "light"): (0.9, 0.4),
        ("cylinder", "heavy"): (0.9, -0.4),
    }
    WEIGHTS = {"light": (0.3, 0.4, 0.5, 0.6, 0.7), "heavy": (1.5, 1.7, 1.9, 2.1, 2.3)}
    HEIGHT = 0.1
    CARRY_Z = 0.3

    @classmethod
    def category(cls, mass: float) -> str:
        return "light" if mass < 1.1 else "heavy"

    @classmethod
    def target_of(cls, shape: str, mass: float) -> np.ndarray:
        return np.array(cls.TARGETS[(shape, cls.category(mass))])

    def draw_scene(self, index, split, rng, n_train, seed, n_valid=0):
        """The 20 training demos are 2 shapes x 2 categories x 5 weights; others are drawn."""
        if split == "train":
            category = ("light", "heavy")[(index // 2) % 2]
            return {"shape": self.SHAPES[index % 2], "mass": self.WEIGHTS[category][(index // 4) % 5]}
        shape = self.SHAPES[int(rng.integers(2))]
        category = ("light", "heavy")[int(rng.integers(2))]
        low, high = min(self.WEIGHTS[category]), max(self.WEIGHTS[category])
        return {"shape": shape, "mass": float(rng.uniform(low, high))}

    def episode_scene(self, rng, params, args):
        self.check_args(args)
        scene = {**self.draw_scene(0, "valid", rng, 0, 0), **args}
        if scene["shape"] not in self.SHAPES:
            raise CnmpError(f"--arg shape={scene['shape']}: expected cube or cylinder")
        try:
            scene["mass"] = float(scene["mass"])
        except (TypeError, ValueError):
            raise CnmpError(f"--arg mass={scene['mass']}: expected a number of kg") from None
        if not 0 < scene["mass"] < 50:
            raise CnmpError(f"--arg mass={scene['mass']}: expected a mass in (0, 50) kg")
        return scene

    def build(self, world, scene):
        z = TABLE_TOP + self.HEIGHT / 2
        if scene["shape"] == "cube":
            obj = world.add_box(
                (0.06, 0.06, self.HEIGHT), scene["mass"], (*self.CENTER, z), color=(0.85, 0.5, 0.1, 1)
            )
        else:
            obj = world.add_cylinder(
                0.02, self.HEIGHT, scene["mass"], (*self.CENTER, z), color=(0.2, 0.4, 0.85, 1)
            )
        world.step(20)
        return Layout(obj, self.target_of(scene["shape"], scene["mass"]), scene=scene)

    def target(self, world, layout):
        """The target follows the mass the object has now (after a mass change)."""
        return self.target_of(layout.scene["shape"], layout.obj.mass)

    def expert(self, env, scene, rec):
        w, obj, target = env.world, env.layout.obj, env.layout.target
        grasp_z = TABLE_TOP + self.HEIGHT - 0.03
        settle(w, rec, 0.3)
        q_above = w.ik([*self.CENTER, self.CARRY_Z])
        move(w, q_above, rec, 1.2)
        move(w, w.ik([*self.CENTER, grasp_z], rest=q_above), rec, 1.0)
        move(w, w.q_command.copy(), rec, 0.6, fingers=0.0, hold_for=obj)
        if w.held is not obj:
            return False
        move(w, q_above, rec, 1.0)
        q_target_above = w.ik([*target, self.CARRY_Z], rest=q_above)
        move(w, q_target_above, rec, 1.6)
        q_place = w.ik([*target, grasp_z + 0.004], rest=q_target_above)
        move(w, q_place, rec, 1.0)
        w.release()
        move(w, q_place, rec, 0.5, fingers=FINGER_OPEN)
        move(w, q_target_above, rec, 1.0)
        return True


class Visual(RobotTask):
    """§7.3: carry an object across the table from the left to the right, between two red obstacles whose
    positions and sizes vary per demo (the rooms heuristic on the table); a fixed top-down camera sees them.

    SM: the gripper position (3), its closure command (1) and the top-down image (per demo; per step
    with ``image_every_step``). A scene is a room {room (6,), y_start, y_end} in room coordinates.
    """

    name = "ur10-visual"
    description = "UR10 carries an object between two red obstacles seen by a top-down camera (thesis §7.3)"
    IMAGE = 32
    channels = [
        Channel("tcp", 3, "motor"),
        Channel("gripper", 1, "motor"),
        Channel("image", IMAGE * IMAGE * 3, "image", (IMAGE, IMAGE, 3)),
    ]
    default_n_demos = 500
    default_n_valid = 20
    default_steps = None
    start_settle_steps = 30  # the CNMP's gripper command closes the fingers, and what both touch is grasped
    scene_keys = ("room", "y_start", "y_end")
    PATH_POINTS = 60  # waypoints of the heuristic path
    REGION_X = (0.45, 1.05)  # the room's width across the path (room v axis)
    REGION_Y = (0.45, -0.45)  # the path runs from +y to -y (room u axis)
    CARRY_Z = 0.135  # the fingertips clear the obstacles, the carried object does not
    PLACE_Z = 0.035
    OBSTACLE_HEIGHT = 0.1

    GAPS = (2 * geometry.ROOM_MARGIN, 0.3)  # wall_gap: the heuristic path passes between; rooms are drawn

    @classmethod
    def arguments(cls):
        return {"image_every_step": False, "paths_per_scene": 1, "wall_gap": geometry.WALL_GAP}

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        gap = float(self.arg("wall_gap"))
        if not self.GAPS[0] - 1e-9 <= gap <= self.GAPS[1]:
            raise CnmpError(
                f"task {self.name}: --arg wall_gap={gap:g}: expected {self.GAPS[0]:g} to {self.GAPS[1]:g} "
                "(room units; narrower, the heuristic path cannot pass between the walls; wider, hardly a "
                "random room fits)"
            )

    @classmethod
    def draw_room(cls, rng: np.random.Generator, room=None, gap: float = geometry.WALL_GAP) -> dict:
        """A random scene (``room`` if given, with a random path across it; else walls at least ``gap``
        apart along the path)."""
        return geometry.draw_room_scene(rng, np.linspace(0, 1, cls.PATH_POINTS), room, gap)

    @classmethod
    def path(cls, scene: dict) -> np.ndarray:
        """The heuristic path of a scene on the table, (PATH_POINTS, 2) x, y; its last point is the target."""
        uv = geometry.room_path(
            scene["room"], scene["y_start"], scene["y_end"], np.linspace(0, 1, cls.PATH_POINTS)
        )
        return cls.to_table(uv)

    @classmethod
    def to_table(cls, uv: np.ndarray) -> np.ndarray:
        """Room coordinates (N, 2) in [0, 1]^2 -> table (x, y) (N, 2)."""
        y = cls.REGION_Y[0] + (cls.REGION_Y[1] - cls.REGION_Y[0]) * uv[:, 0]
        x = cls.REGION_X[0] + (cls.REGION_X[1] - cls.REGION_X[0]) * uv[:, 1]
        return np.stack([x, y], axis=1)

    @classmethod
    def to_room(cls, xy: np.ndarray) -> np.ndarray:
        """Table (x, y) (N, 2) -> room coordinates (N, 2), the inverse of ``to_table``."""
        u = (xy[:, 1] - cls.REGION_Y[0]) / (cls.REGION_Y[1] - cls.REGION_Y[0])
        v = (xy[:, 0] - cls.REGION_X[0]) / (cls.REGION_X[1] - cls.REGION_X[0])
        return np.stack([u, v], axis=1)

    def draw_scene(self, index, split, rng, n_train, seed, n_valid=0):
        """With ``paths_per_scene`` k > 1, k consecutive demos of a split share one room (drawn from the
        recording's seed and the scene's number) and differ in their start and end, so that no image tells
        the end. ``wall_gap``: the least free length between a demo room's walls along the path."""
        k, gap = int(self.arg("paths_per_scene")), float(self.arg("wall_gap"))
        if k <= 1:
            return self.draw_room(rng, gap=gap)
        stream = {"train": 0, "valid": 1}.get(split, 2)  # test scenes: a stream of their own
        shared = np.random.default_rng([seed, SCENE_STREAM, stream, index // k])
        return self.draw_room(rng, room=self.draw_room(shared, gap=gap)["room"])

    def episode_scene(self, rng, params, args):
        self.check_args(args)
        if args and set(args) != set(self.scene_keys):
            raise CnmpError(f"--arg: ur10-visual takes a whole scene, {', '.join(self.scene_keys)}")
        return dict(args) if args else self.draw_room(rng)

    def build(self, world, scene):
        obstacles = []
        for u0, u1, v0, v1 in geometry.room_walls(scene["room"]):
            corners = self.to_table(np.array([[u0, v0], [u1, v1]]))
            obstacles.append(
                world.add_box(
                    (*np.abs(corners[1] - corners[0]), self.OBSTACLE_HEIGHT),
                    0.0,
                    (*corners.mean(axis=0), TABLE_TOP + self.OBSTACLE_HEIGHT / 2),
                    color=(0.9, 0.1, 0.1, 1),
                )
            )
        path = self.path(scene)
        obj = world.add_box((0.04, 0.04, 0.06), 0.2, (*path[0], TABLE_TOP + 0.03), color=(0.1, 0.6, 0.2, 1))
        world.step(20)
        world.reset_arm(world.ik([*path[0], TABLE_TOP + self.PLACE_Z]))  # open around the object
        staged = [(obj, *world.pose(obj))]  # the camera draws the object here, as the demos' images saw it
        return Layout(obj, path[-1], watch=obstacles, movable=obstacles, scene=scene, staged=staged)

    def camera(self, world, layout):
        """The top-down image (IMAGE, IMAGE, 3) of the obstacles, the rest of the workcell drawn as every
        demo's image saw it: the arm at HOME and the object where it stood when the scene was built
        (``layout.staged``), so that an image re-rendered mid-run, when an obstacle moves, shows only what
        moved, as an image the model knows."""
        center = (np.mean(self.REGION_X), np.mean(self.REGION_Y))
        return world.top_down_image_staged(self.IMAGE, center, 1.0, layout.staged)

    def expert(self, env, scene, rec):
        w, obj = env.world, env.layout.obj
        path = self.path(scene)
        self._frames: list[np.ndarray] = []  # the image of every tick, with image_every_step
        if self.arg("image_every_step"):  # the object drawn where it is: the frames follow the carry
            as_it_is = replace(env.layout, staged=[])
            rec.hooks.append(lambda world, tick: self._frames.append(self.camera(world, as_it_is)))
        q_start = w.q_command.copy()
        move(w, q_start, rec, 0.5, fingers=0.0, hold_for=obj)
        if w.held is not obj:
            return False
        q = w.ik([*path[0], self.CARRY_Z], rest=q_start)
        move(w, q, rec, 0.6)
        waypoints = []
        for xy in path[1:]:
            q = w.ik([*xy, self.CARRY_Z], rest=q)
            waypoints.append(q)
        move_through(w, np.array(waypoints), rec)
        q_place = w.ik([*path[-1], TABLE_TOP + self.PLACE_Z], rest=q)
        move(w, q_place, rec, 0.6)
        w.release()
        move(w, q_place, rec, 0.5, fingers=FINGER_OPEN)  # the opening is recorded: the CNMP learns to let go
        settle(w, rec, 0.3)
        return True

    def demo(self, rec, scene, image=None):
        frames = np.stack(self._frames) if self._frames else np.repeat(self.env.image[None], len(rec.t), 0)
        return super().demo(rec, scene, frames)
