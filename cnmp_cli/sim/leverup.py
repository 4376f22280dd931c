"""The lever-up world of the thesis's chapter 3: a plane and one flat prism at a time, in a headless
PyBullet client; a point of an edge is pushed up, slowly, until the prism tilts, and the corners still on
the ground are read."""

from __future__ import annotations

import math
import os

import numpy as np
import pybullet_data

from cnmp_cli.sim import pybullet as p

THICKNESS = 0.02  # m
TILT = 0.2  # rad of tilt at which the supports are read: a corner 2 cm off the turning edge has risen 4 mm
SUPPORT_Z = 0.004  # m: a corner this close to the ground supports the lever-up
# s for the lifting force to ramp to twice the prism's weight: slow enough for a quasi-static lift, the
# prism turning about the edge that needs the least force wherever the next edge needs 5 % more
# (`python -m studies.lever_up.lift_speed`, docs/sweeps/lever-up-mlp.md, "A slow lift")
RAMP_S = 32.0


class LeverUpWorld:
    """A plane and one prism at a time, in a headless PyBullet client."""

    def __init__(self) -> None:
        self.p = p
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(1 / 240, physicsClientId=self.client)
        p.loadURDF(os.path.join(pybullet_data.getDataPath(), "plane.urdf"), physicsClientId=self.client)
        self.body: int | None = None

    def set_shape(self, corners: np.ndarray, centroid: np.ndarray) -> None:
        """Replace the prism by one with these corners (K, 2), its centre of mass at ``centroid`` (2,)."""
        p, c = self.p, self.client
        self._remove_body()  # PyBullet keeps a collision shape once used: one per shape, not per lever-up
        self.local = corners - centroid
        self.offset = np.asarray(centroid)
        half = THICKNESS / 2
        vertices = [[x, y, z] for z in (-half, half) for x, y in self.local]
        self.shape = p.createCollisionShape(p.GEOM_MESH, vertices=vertices, physicsClientId=c)

    def _remove_body(self) -> None:
        if self.body is not None:
            self.p.removeBody(self.body, physicsClientId=self.client)
            self.body = None

    def _new_body(self) -> None:
        """The prism anew, at rest flat on the plane: no contact state of an earlier lever-up carries over."""
        p, c = self.p, self.client
        self._remove_body()
        self.body = p.createMultiBody(1.0, self.shape, basePosition=[0, 0, THICKNESS / 2], physicsClientId=c)
        p.changeDynamics(self.body, -1, lateralFriction=1.0, physicsClientId=c)

    def lever_up(self, point: np.ndarray, ramp_s: float = RAMP_S, tilt: float = TILT) -> np.ndarray:
        """Lift at ``point`` (2,) (shape coordinates), the upward force ramping to twice the prism's weight
        over ``ramp_s``, until the prism tilts by ``tilt`` rad; supports (K,) bool. Each lever-up starts
        from a new body, so its labels do not depend on the lever-ups before it."""
        p, c = self.p, self.client
        self._new_body()
        for _ in range(10):
            p.stepSimulation(physicsClientId=c)
        ax, ay = (float(v) for v in np.asarray(point) - self.offset)  # body frame, at mid-thickness
        cos_tilt, steps = math.cos(tilt), int(ramp_s * 240)
        for i in range(steps):
            (px, py, pz), (qx, qy, qz, qw) = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
            if 1 - 2 * (qx * qx + qy * qy) <= cos_tilt:  # the body's z axis against the world's
                break
            world_at = [  # the point's rotation by the quaternion, plus the position
                px + (1 - 2 * (qy * qy + qz * qz)) * ax + 2 * (qx * qy - qz * qw) * ay,
                py + 2 * (qx * qy + qz * qw) * ax + (1 - 2 * (qx * qx + qz * qz)) * ay,
                pz + 2 * (qx * qz - qy * qw) * ax + 2 * (qy * qz + qx * qw) * ay,
            ]
            force = 9.81 * 2.0 * (i + 1) / steps  # ramps to twice the weight
            p.applyExternalForce(self.body, -1, [0, 0, force], world_at, p.WORLD_FRAME, physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        bottom = np.column_stack([self.local, np.full(len(self.local), -THICKNESS / 2)])
        z = (bottom @ rot.T + np.asarray(pos))[:, 2]
        return z < SUPPORT_Z

    def close(self) -> None:
        self.p.disconnect(self.client)
