"""The thesis's robot tasks on the simulated UR10: pick-and-place over a wall (§7.4), containers sorted by
shape and weight (§7.5) and visual obstacle avoidance (§7.3). Each demo is a scripted expert executed
physically; it is kept only if the simulation shows the task achieved, else retried with a new draw."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from cnmp_cli.data.format import Channel, Demo
from cnmp_cli.data.tasks import Rooms, Task, register
from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.expert import CONTROL_HZ, Recording, move, move_through, settle
from cnmp_cli.sim.world import FINGER_OPEN, TABLE_TOP, Body, World

RENDER_SIZE = (200, 150)
SCENE_STREAM = 7919  # ur10-visual draws shared scenes from (seed, SCENE_STREAM, split, scene), not (seed, i)
GRASPING = 0.5  # a predicted gripper closure above which the hand holds what both fingers touch


@dataclass
class Episode:
    """One closed-loop run's scene: the object to move, where it must end, what must not be touched."""

    obj: Body
    target: np.ndarray  # (2,) x, y on the table
    watch: list[Body]
    params: np.ndarray | None = None  # gamma (P,)
    image: np.ndarray | None = None  # the image channel's current view
    settings: dict = field(default_factory=dict)


class RobotTask(Task):
    """A task in the PyBullet world. ``attempts`` and ``successes`` count expert runs before retries."""

    max_retries: ClassVar[int] = 5
    # what the actuators can reach: a predicted closure beyond [0, 1] is tracked as its nearest bound
    ACTUATOR_LIMITS: ClassVar[dict[str, tuple[float, float]]] = {"gripper": (0.0, 1.0)}

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._world: World | None = None
        self.attempts = 0
        self.successes = 0
        self.frames: list[np.ndarray] | None = None

    @property
    def world(self) -> World:
        if self._world is None:
            self._world = World()
        return self._world

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None

    def make_demo(self, index, n_train, steps, rng, split):
        for _ in range(self.max_retries):
            self.world.clear()
            recording = Recording(hooks=[self.capture_frame] if self.frames is not None else [])
            self.attempts += 1
            demo = self.run_expert(index, split, rng, recording)
            if demo is not None:
                self.successes += 1
                return demo
            if self.frames is not None:
                self.frames.clear()
        raise CnmpError(
            f"task {self.name}: the scripted expert failed {self.max_retries} times on demo {index}"
        )

    def run_expert(self, index: int, split: str, rng: np.random.Generator, rec: Recording) -> Demo | None:
        """Run the expert once; the demo if the simulation shows success, else None."""
        raise NotImplementedError

    # --- closed-loop execution (cnmp execute) ------------------------------------------------------------
    def start_episode(self, rng: np.random.Generator, params: np.ndarray | None, args: dict) -> Episode:
        """Build a scene for execution (the arm at its demos' start) and return what to check."""
        raise NotImplementedError

    def measure(self, episode: Episode) -> dict[str, np.ndarray]:
        """The SM channels as the sensors read them now: name -> (dim,)."""
        raise NotImplementedError

    def arm_target(self, targets: dict[str, np.ndarray]) -> np.ndarray:
        """Joint setpoint (6,) for predicted motor values (joint angles, or a TCP position through IK)."""
        if "joints" in targets:
            return targets["joints"]
        return self.world.ik(targets["tcp"])

    def drive(self, episode: Episode, targets: dict[str, np.ndarray], q_target: np.ndarray) -> None:
        """One physics step toward the predicted motor values; the predicted gripper closure sets the
        fingers, holds what they touch above GRASPING and lets go below it."""
        w = self.world
        closure = float(np.clip(targets["gripper"][0], 0.0, 1.0))
        w.command(q_target, (1.0 - closure) * FINGER_OPEN)
        w.step()
        if w.held is None and closure > GRASPING:
            w.grasp(episode.obj)
        elif w.held is not None and closure < GRASPING:
            w.release()

    def outcome(self, episode: Episode, touched: bool) -> dict:
        """Task success, judged from the simulation alike for the expert's demos and for ``execute``: the
        object released, upright, on the table within 3 cm of its target, and no watched body touched."""
        pos, _ = self.world.pose(episode.obj)
        error = float(np.linalg.norm(pos[:2] - episode.target))
        upright = self.world.upright(episode.obj)
        placed = error < 0.03 and upright and self.world.held is None and pos[2] < TABLE_TOP + 0.3
        return {
            "success": bool(placed and not touched),
            "placement_error_m": error,
            "upright": upright,
            "touched": touched,
        }

    # --- rendering ---------------------------------------------------------------------------------------
    def start_render(self) -> None:
        """Capture frames of the next demo for ``save_render``."""
        self.frames = []

    def capture_frame(self, world: World, tick: int) -> None:
        if tick % 2 == 0:
            self.frames.append(world.perspective_image(*RENDER_SIZE))

    def save_render(self, path: Path) -> Path:
        from PIL import Image

        if not self.frames:
            raise CnmpError(f"--render {path}: no frames were captured")
        images = [Image.fromarray(f) for f in self.frames]
        path.parent.mkdir(parents=True, exist_ok=True)
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(2000 / CONTROL_HZ), loop=0)
        self.frames = None
        return path


def _demo(rec: Recording, obs: dict[str, np.ndarray], params=None) -> Demo:
    arrays = rec.arrays()
    return Demo(
        "",
        arrays["t"],
        {k: np.asarray(v, dtype=np.float32) for k, v in obs.items()},
        params=None if params is None else np.asarray(params, dtype=np.float32),
        actions=arrays["actions"].astype(np.float32),
    )


@register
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
    PICK = np.array([0.62, 0.32])
    PLACE = np.array([0.62, -0.32])
    WALL = (0.04, 0.5)  # thickness along y, length along x (m)
    TRAIN_SETTINGS = [[o, w] for o in (2, 6) for w in (2, 4, 6, 8)]
    VALID_SETTINGS = [[4, 5]]

    @classmethod
    def arguments(cls):
        return {"settings": cls.TRAIN_SETTINGS, "valid_settings": cls.VALID_SETTINGS}

    @staticmethod
    def object_height(h_o: float) -> float:
        return 0.04 + 0.02 * h_o

    @staticmethod
    def wall_height(h_w: float) -> float:
        return 0.05 * h_w

    def setting(self, index: int, split: str, n_train: int) -> tuple[float, float]:
        key = "settings" if split == "train" else "valid_settings"
        settings = self.kwargs.get(key, self.arguments()[key])
        i = index if split == "train" else index - n_train
        h_o, h_w = settings[i % len(settings)]
        return float(h_o), float(h_w)

    def build_scene(self, h_o: float, h_w: float) -> tuple[Body, Body]:
        w = self.world
        height = self.object_height(h_o)
        wall_h = self.wall_height(h_w)
        wall = w.add_box(
            (self.WALL[1], self.WALL[0], wall_h),
            0.0,
            (self.PICK[0], 0.0, TABLE_TOP + wall_h / 2),
            color=(0.55, 0.55, 0.6, 1),
        )
        obj = w.add_box(
            (0.05, 0.05, height), 0.3, (*self.PICK, TABLE_TOP + height / 2), color=(0.1, 0.6, 0.2, 1)
        )
        w.step(20)
        return obj, wall

    def make_demo(self, index, n_train, steps, rng, split):
        self._setting = self.setting(index, split, n_train)
        return super().make_demo(index, n_train, steps, rng, split)

    def start_episode(self, rng, params, args):
        if params is None:
            raise CnmpError("ur10-pick-place needs --params h_o=...,h_w=...")
        self.world.clear()
        obj, wall = self.build_scene(float(params[0]), float(params[1]))
        return Episode(obj, self.PLACE.copy(), [wall], params=np.asarray(params, dtype=np.float32))

    def measure(self, episode):
        w = self.world
        return {
            "joints": w.joint_positions(),
            "gripper": np.array([w.gripper_closure()]),
            "fingers": w.finger_positions(),
        }

    def run_expert(self, index, split, rng, rec):
        w = self.world
        h_o, h_w = self._setting
        obj, wall = self.build_scene(h_o, h_w)
        rec.watch.append(wall.id)
        height, wall_h = self.object_height(h_o), self.wall_height(h_w)
        grasp_z = TABLE_TOP + height - 0.025  # fingertips around the top 4 cm of the object
        carry_z = TABLE_TOP + wall_h + 0.06 + (grasp_z - TABLE_TOP)  # object bottom 6 cm above the wall
        lift_z = grasp_z + 0.08
        settle(w, rec, 0.3)
        q_above = w.ik([*self.PICK, lift_z])
        move(w, q_above, rec, 1.6)
        move(w, w.ik([*self.PICK, grasp_z], rest=q_above), rec, 1.0)
        move(w, w.q_command.copy(), rec, 0.6, fingers=0.0, hold_for=obj)
        if w.held is not obj:
            return None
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
        if not self.outcome(Episode(obj, self.PLACE.copy(), [wall]), any(rec.contacts.values()))["success"]:
            return None
        arrays = rec.arrays()
        return _demo(rec, {k: arrays[k] for k in ("joints", "gripper", "fingers")}, [h_o, h_w])


@register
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

    def container(self, index: int, split: str, rng) -> tuple[str, float]:
        """(shape, mass): the 20 training demos are 2 shapes x 2 categories x 5 weights; others are drawn."""
        if split == "train":
            shape = ("cube", "cylinder")[index % 2]
            category = ("light", "heavy")[(index // 2) % 2]
            return shape, self.WEIGHTS[category][(index // 4) % 5]
        shape = ("cube", "cylinder")[int(rng.integers(2))]
        category = ("light", "heavy")[int(rng.integers(2))]
        low, high = min(self.WEIGHTS[category]), max(self.WEIGHTS[category])
        return shape, float(rng.uniform(low, high))

    def add_container(self, shape: str, mass: float) -> Body:
        z = TABLE_TOP + self.HEIGHT / 2
        if shape == "cube":
            return self.world.add_box(
                (0.06, 0.06, self.HEIGHT), mass, (*self.CENTER, z), color=(0.85, 0.5, 0.1, 1)
            )
        return self.world.add_cylinder(0.02, self.HEIGHT, mass, (*self.CENTER, z), color=(0.2, 0.4, 0.85, 1))

    def make_demo(self, index, n_train, steps, rng, split):
        self._container = self.container(index, split, rng)
        return super().make_demo(index, n_train, steps, rng, split)

    def start_episode(self, rng, params, args):
        shape, mass = self.container(0, "valid", rng)
        shape, mass = args.get("shape", shape), float(args.get("mass", mass))
        if shape not in ("cube", "cylinder"):
            raise CnmpError(f"--arg shape={shape}: expected cube or cylinder")
        self.world.clear()
        obj = self.add_container(shape, mass)
        self.world.step(20)
        target = np.array(self.TARGETS[(shape, self.category(mass))])
        return Episode(obj, target, [], settings={"shape": shape, "mass": mass})

    def measure(self, episode):
        w = self.world
        return {
            "tcp": w.tcp_pose()[0],
            "gripper": np.array([w.gripper_closure()]),
            "aperture": np.array([w.finger_positions().sum()]),
            "wrench": w.wrench(),
        }

    def target_of(self, shape: str, mass: float) -> np.ndarray:
        return np.array(self.TARGETS[(shape, self.category(mass))])

    def outcome(self, episode, touched):
        # the target follows the weight the object has at the end (after a mass change)
        episode.target = self.target_of(episode.settings["shape"], episode.obj.mass)
        return super().outcome(episode, touched)

    def run_expert(self, index, split, rng, rec):
        w = self.world
        shape, mass = self._container
        obj = self.add_container(shape, mass)
        w.step(20)
        target = np.array(self.TARGETS[(shape, self.category(mass))])
        grasp_z = TABLE_TOP + self.HEIGHT - 0.03
        settle(w, rec, 0.3)
        q_above = w.ik([*self.CENTER, self.CARRY_Z])
        move(w, q_above, rec, 1.2)
        move(w, w.ik([*self.CENTER, grasp_z], rest=q_above), rec, 1.0)
        move(w, w.q_command.copy(), rec, 0.6, fingers=0.0, hold_for=obj)
        if w.held is not obj:
            return None
        move(w, q_above, rec, 1.0)
        q_target_above = w.ik([*target, self.CARRY_Z], rest=q_above)
        move(w, q_target_above, rec, 1.6)
        q_place = w.ik([*target, grasp_z + 0.004], rest=q_target_above)
        move(w, q_place, rec, 1.0)
        w.release()
        move(w, q_place, rec, 0.5, fingers=FINGER_OPEN)
        move(w, q_target_above, rec, 1.0)
        episode = Episode(obj, target, [], settings={"shape": shape, "mass": mass})
        if not self.outcome(episode, False)["success"]:
            return None
        arrays = rec.arrays()
        arrays["aperture"] = arrays["fingers"].sum(axis=1, keepdims=True)
        return _demo(rec, {k: arrays[k] for k in ("tcp", "gripper", "aperture", "wrench")})


@register
class Visual(RobotTask):
    """§7.3: carry an object across the table from the left to the right, between two red obstacles whose
    positions and sizes vary per demo (the rooms heuristic on the table); a fixed top-down camera sees them.

    SM: the gripper position (3), its closure command (1) and the top-down image (per demo; per step
    with ``image_every_step``).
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
    PATH_POINTS = 60  # waypoints of the heuristic path
    REGION_X = (0.45, 1.05)  # the room's width across the path (room v axis)
    REGION_Y = (0.45, -0.45)  # the path runs from +y to -y (room u axis)
    CARRY_Z = 0.135  # the fingertips clear the obstacles, the carried object does not
    OBSTACLE_HEIGHT = 0.1

    @classmethod
    def arguments(cls):
        return {"image_every_step": False, "paths_per_scene": 1}

    @classmethod
    def scene(cls, rng: np.random.Generator, room: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A room (6,) (``room`` if given) and a heuristic path across it on the table, (PATH_POINTS, 2) x, y;
        the path's last point is the place target."""
        room, uv = Rooms.room_and_path(rng, np.linspace(0, 1, cls.PATH_POINTS), room)
        return room, cls.to_table(uv)

    def demo_scene(self, index: int, split: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Demo ``index``'s ``scene``. With ``paths_per_scene`` k > 1, k consecutive demos of a split share
        one room (drawn from the recording's seed and the scene's number) and differ in their start and
        end, so that no image tells the end."""
        k = int(self.kwargs.get("paths_per_scene", 1))
        if k <= 1:
            return self.scene(rng)
        seed = int(np.atleast_1d(rng.bit_generator.seed_seq.entropy)[0])  # demo i is drawn from (seed, i)
        shared = np.random.default_rng([seed, SCENE_STREAM, int(split == "valid"), index // k])
        return self.scene(rng, room=self.scene(shared)[0])

    @classmethod
    def to_table(cls, uv: np.ndarray) -> np.ndarray:
        """Room coordinates (N, 2) in [0, 1]^2 -> table (x, y) (N, 2)."""
        y = cls.REGION_Y[0] + (cls.REGION_Y[1] - cls.REGION_Y[0]) * uv[:, 0]
        x = cls.REGION_X[0] + (cls.REGION_X[1] - cls.REGION_X[0]) * uv[:, 1]
        return np.stack([x, y], axis=1)

    def add_obstacles(self, room: np.ndarray) -> list[Body]:
        bodies = []
        for u0, u1, v0, v1 in Rooms.walls(room):
            corners = self.to_table(np.array([[u0, v0], [u1, v1]]))
            center = corners.mean(axis=0)
            size = np.abs(corners[1] - corners[0])
            bodies.append(
                self.world.add_box(
                    (*size, self.OBSTACLE_HEIGHT),
                    0.0,
                    (*center, TABLE_TOP + self.OBSTACLE_HEIGHT / 2),
                    color=(0.9, 0.1, 0.1, 1),
                )
            )
        return bodies

    def start_episode(self, rng, params, args):
        w = self.world
        w.clear()
        room, path = self.scene(rng)
        obstacles = self.add_obstacles(room)
        obj = w.add_box((0.04, 0.04, 0.06), 0.2, (*path[0], TABLE_TOP + 0.03), color=(0.1, 0.6, 0.2, 1))
        w.step(20)
        w.reset_arm(w.ik([*path[0], TABLE_TOP + 0.035]))  # open around the object, as the demos start:
        w.step(30)  # the CNMP's gripper command closes the fingers, and what both touch is grasped
        return Episode(obj, path[-1], obstacles, image=self.camera(), settings={"room": room.tolist()})

    def measure(self, episode):
        return {"tcp": self.world.tcp_pose()[0], "gripper": np.array([self.world.gripper_closure()])}

    def camera(self) -> np.ndarray:
        """The top-down image (IMAGE, IMAGE, 3) of the obstacles, the arm drawn at HOME as in every demo's
        image (so that an image re-rendered mid-run, when an obstacle moves, is one the model knows)."""
        center = (np.mean(self.REGION_X), np.mean(self.REGION_Y))
        return self.world.top_down_image_arm_home(self.IMAGE, center, extent=1.0)

    def run_expert(self, index, split, rng, rec):
        w = self.world
        room, path = self.demo_scene(index, split, rng)
        obstacles = self.add_obstacles(room)
        rec.watch += [b.id for b in obstacles]
        start = path[0]
        obj = w.add_box((0.04, 0.04, 0.06), 0.2, (*start, TABLE_TOP + 0.03), color=(0.1, 0.6, 0.2, 1))
        w.step(20)
        image = self.camera()
        per_step: list[np.ndarray] = []
        if self.kwargs.get("image_every_step"):
            rec.hooks.append(lambda world, tick: per_step.append(self.camera()))
        q_start = w.ik([*start, TABLE_TOP + 0.035])
        w.reset_arm(q_start)
        move(w, q_start, rec, 0.5, fingers=0.0, hold_for=obj)
        if w.held is not obj:
            return None
        q = w.ik([*start, self.CARRY_Z], rest=q_start)
        move(w, q, rec, 0.6)
        waypoints = []
        for xy in path[1:]:
            q = w.ik([*xy, self.CARRY_Z], rest=q)
            waypoints.append(q)
        move_through(w, np.array(waypoints), rec)
        q_place = w.ik([*path[-1], TABLE_TOP + 0.035], rest=q)
        move(w, q_place, rec, 0.6)
        w.release()
        move(w, q_place, rec, 0.5, fingers=FINGER_OPEN)  # the opening is recorded: the CNMP learns to let go
        settle(w, rec, 0.3)
        if not self.outcome(Episode(obj, path[-1], obstacles), any(rec.contacts.values()))["success"]:
            return None
        arrays = rec.arrays()
        images = np.stack(per_step) if per_step else np.repeat(image[None], len(arrays["t"]), axis=0)
        return _demo(rec, {"tcp": arrays["tcp"], "gripper": arrays["gripper"], "image": images})
