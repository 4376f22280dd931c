"""``ur10-containers`` (§7.5): carry a container whose shape and weight decide where it goes."""

from __future__ import annotations

import numpy as np

from cnmp_cli.data.format import Channel
from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.env import Layout
from cnmp_cli.sim.expert import move, settle
from cnmp_cli.sim.world import FINGER_OPEN, TABLE_TOP
from cnmp_cli.tasks.robot import RobotTask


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
