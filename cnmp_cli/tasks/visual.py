"""``ur10-visual`` (§7.3): reach past an obstacle seen only in the camera image."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cnmp_cli.data.format import Channel
from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.env import Layout
from cnmp_cli.sim.expert import move, move_through, settle
from cnmp_cli.sim.world import FINGER_OPEN, TABLE_TOP
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.robot import RobotTask

SCENE_STREAM = 7919  # ur10-visual draws shared scenes from (seed, SCENE_STREAM, split, scene), not (seed, i)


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
