"""``ur10-pick-place`` (§7.4): pick an object of height h_o and place it over a wall of height h_w."""

from __future__ import annotations

import math

import numpy as np

from cnmp_cli.data.format import Channel
from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.env import Layout
from cnmp_cli.sim.expert import move, move_through, settle
from cnmp_cli.sim.world import FINGER_OPEN, TABLE_TOP
from cnmp_cli.tasks.robot import RobotTask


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
