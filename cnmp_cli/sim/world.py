"""A headless PyBullet world: a table, the UR10 with a two-finger gripper and a wrist F/T sensor.

The UR10 comes from the ``example-robot-data`` package (found through ``importlib.metadata``, never
downloaded). The gripper is a small URDF of our own joined to the UR10's ``ee_link`` (the flange, UR's
``tool0`` position) by the fixed joint ``ft_sensor_joint``, whose PyBullet force/torque sensor is the wrist
F/T sensor. Units: metres, radians, seconds, newtons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet_data

from cnmp_cli.sim import pybullet as p
from cnmp_cli.sim.ur10 import (
    ARM_EFFORTS,
    ARM_JOINTS,
    ARM_MAX_VELOCITY,
    ARM_SPEED_LIMITS,
    FINGER_JOINTS,
    FINGER_OPEN,
    HOME,
    TABLE_TOP,
    dh_forward_kinematics,
    dh_frames,
    robot_urdf,
    rotation_error,
    ur10_share_dir,
)

PHYSICS_HZ = 240


@dataclass
class Body:
    """A simulated object: its PyBullet id, mass (kg), shape name and size."""

    id: int
    mass: float
    shape: str
    size: tuple[float, ...]


class World:
    """The simulated UR10 workcell in one PyBullet DIRECT client. ``step`` advances 1/240 s."""

    def __init__(self, seed: int = 0) -> None:
        self.client = p.connect(p.DIRECT)
        self.rng = np.random.default_rng(seed)
        pc = self.client
        p.setAdditionalSearchPath(str(ur10_share_dir()), physicsClientId=pc)
        p.setGravity(0, 0, -9.81, physicsClientId=pc)
        p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=pc)
        self.plane = p.loadURDF(
            str(Path(pybullet_data.getDataPath()) / "plane.urdf"), [0, 0, -0.75], physicsClientId=pc
        )
        self.bodies: list[Body] = []
        self.table = self.add_box(
            (1.4, 1.6, 0.75), 0.0, (0.55, 0.0, TABLE_TOP - 0.375), color=(0.72, 0.6, 0.45, 1)
        )
        self.robot = p.loadURDF(
            str(robot_urdf()),
            [0, 0, TABLE_TOP],
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=pc,
        )
        names = {
            p.getJointInfo(self.robot, j, physicsClientId=pc)[1].decode(): j
            for j in range(p.getNumJoints(self.robot, physicsClientId=pc))
        }
        links = {
            p.getJointInfo(self.robot, j, physicsClientId=pc)[12].decode(): j
            for j in range(p.getNumJoints(self.robot, physicsClientId=pc))
        }
        self.arm = [names[n] for n in ARM_JOINTS]
        self.fingers = [names[n] for n in FINGER_JOINTS]
        self.ft_joint = names["ft_sensor_joint"]
        self.tcp_link = links["tcp"]
        self.flange_link = links["ee_link"]
        self.base_frame_link = links["base"]
        self.arm_limits = np.array(
            [p.getJointInfo(self.robot, j, physicsClientId=pc)[8:10] for j in self.arm]
        )
        p.enableJointForceTorqueSensor(self.robot, self.ft_joint, True, physicsClientId=pc)
        for j in self.fingers:
            p.changeDynamics(self.robot, j, lateralFriction=1.5, physicsClientId=pc)
        self._grasp: int | None = None
        self.held: Body | None = None
        self.reset_arm(HOME)
        self._world_T_base = self._link_matrix(self.base_frame_link)
        self._flange_T_tcp = np.linalg.inv(
            self._world_T_base @ dh_forward_kinematics(HOME)
        ) @ self._link_matrix(self.tcp_link)
        self._tool_down = self.tcp_forward(HOME)[:3, :3]

    # --- scene -------------------------------------------------------------------------------------------
    def add_box(self, size, mass, position, color=(0.8, 0.2, 0.2, 1), yaw: float = 0.0) -> Body:
        """A box of full extents ``size`` (3,), at ``position`` (3,) (its centre)."""
        half = [s / 2 for s in size]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=color, physicsClientId=self.client)
        return self._add(col, vis, mass, position, yaw, "box", tuple(size))

    def add_cylinder(self, radius, height, mass, position, color=(0.2, 0.4, 0.8, 1)) -> Body:
        col = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=self.client
        )
        vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=color, physicsClientId=self.client
        )
        return self._add(col, vis, mass, position, 0.0, "cylinder", (radius, height))

    def _add(self, col, vis, mass, position, yaw, shape, size) -> Body:
        orn = p.getQuaternionFromEuler([0, 0, yaw])
        body_id = p.createMultiBody(mass, col, vis, list(position), orn, physicsClientId=self.client)
        if mass > 0:
            p.changeDynamics(
                body_id,
                -1,
                lateralFriction=1.2,
                spinningFriction=0.002,
                rollingFriction=0.0005,
                physicsClientId=self.client,
            )
        body = Body(body_id, mass, shape, size)
        self.bodies.append(body)
        return body

    def remove(self, body: Body) -> None:
        if self.held is body:
            self.release()
        p.removeBody(body.id, physicsClientId=self.client)
        self.bodies.remove(body)

    def clear(self) -> None:
        """Remove every added object (the table stays) and open the hand at HOME."""
        for body in list(self.bodies):
            if body is not self.table:
                self.remove(body)
        self.reset_arm(HOME)

    def set_mass(self, body: Body, mass: float) -> None:
        p.changeDynamics(body.id, -1, mass=mass, physicsClientId=self.client)
        body.mass = mass

    def move_body(self, body: Body, shift) -> None:
        """Teleport ``body`` by ``shift`` (2,) m on the table, keeping its height and orientation."""
        pos, orn = p.getBasePositionAndOrientation(body.id, physicsClientId=self.client)
        moved = [pos[0] + float(shift[0]), pos[1] + float(shift[1]), pos[2]]
        p.resetBasePositionAndOrientation(body.id, moved, orn, physicsClientId=self.client)

    def pose(self, body: Body) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(body.id, physicsClientId=self.client)
        return np.array(pos), np.array(orn)

    def upright(self, body: Body, tol_deg: float = 10.0) -> bool:
        """Whether the body's z axis is within ``tol_deg`` of vertical."""
        _, orn = self.pose(body)
        z = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        return bool(z[2] > math.cos(math.radians(tol_deg)))

    def touching(self, a: int, b: int) -> bool:
        return bool(p.getContactPoints(a, b, physicsClientId=self.client))

    def hand_touches(self, body: int) -> bool:
        """Whether the robot, or the object it holds, is in contact with ``body``."""
        return self.touching(self.robot, body) or (
            self.held is not None and self.touching(self.held.id, body)
        )

    # --- robot state -------------------------------------------------------------------------------------
    def reset_arm(self, q: np.ndarray, fingers: float = FINGER_OPEN) -> None:
        """Teleport the arm to ``q`` (6,) with the fingers at ``fingers`` (used only between demos)."""
        self.release()
        for j, angle in zip(self.arm, q, strict=True):
            p.resetJointState(self.robot, j, float(angle), 0.0, physicsClientId=self.client)
        for j in self.fingers:
            p.resetJointState(self.robot, j, fingers, 0.0, physicsClientId=self.client)
        self.q_command = np.array(q, dtype=float)
        self.finger_command = fingers
        self._sent: list[float | None] = [None] * 7  # the motor targets last sent: 6 arm joints, fingers
        self._apply_commands()

    def knock_joints(self, offsets) -> None:
        """Displace the arm's joints by ``offsets`` (6,) rad at once (a knock; the setpoint stays)."""
        for j, offset, q in zip(self.arm, offsets, self.joint_positions(), strict=True):
            p.resetJointState(self.robot, j, float(q + offset), physicsClientId=self.client)

    def push_hand(self, force) -> None:
        """Apply ``force`` (3,) N, in the world frame, at the TCP for the next physics step."""
        p.applyExternalForce(
            self.robot,
            self.tcp_link,
            [float(f) for f in force],
            self.tcp_pose()[0].tolist(),
            p.WORLD_FRAME,
            physicsClientId=self.client,
        )

    def joint_positions(self) -> np.ndarray:
        """Measured arm joint angles (6,)."""
        return np.array([s[0] for s in p.getJointStates(self.robot, self.arm, physicsClientId=self.client)])

    def joint_velocities(self) -> np.ndarray:
        return np.array([s[1] for s in p.getJointStates(self.robot, self.arm, physicsClientId=self.client)])

    def finger_positions(self) -> np.ndarray:
        """Measured finger joint positions (2,), 0 = closed at the centre."""
        return np.array(
            [s[0] for s in p.getJointStates(self.robot, self.fingers, physicsClientId=self.client)]
        )

    def gripper_closure(self) -> float:
        """The commanded closure of the hand: 0 fully open .. 1 fully closed (the gripper's motor state)."""
        return 1.0 - self.finger_command / FINGER_OPEN

    def wrench(self) -> np.ndarray:
        """The wrist F/T reading (6,): force (N) and torque (N m) in the sensor frame.

        Sign as PyBullet reports the joint reaction: with the tool pointing down, a held mass m adds
        about m*g to the force along the tool axis.
        """
        return np.array(p.getJointState(self.robot, self.ft_joint, physicsClientId=self.client)[2])

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and quaternion (4,) of the point between the fingertips, in the world frame."""
        state = p.getLinkState(
            self.robot, self.tcp_link, computeForwardKinematics=True, physicsClientId=self.client
        )
        return np.array(state[4]), np.array(state[5])

    def _link_matrix(self, link: int) -> np.ndarray:
        """A link frame's pose (4, 4) in the world, as simulated."""
        s = p.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
        T = np.eye(4)
        T[:3, :3] = np.array(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)
        T[:3, 3] = s[4]
        return T

    def flange_in_base(self) -> np.ndarray:
        """The flange pose (4, 4) in UR's ``base`` frame (the frame of the DH table), as simulated."""
        return np.linalg.inv(self._link_matrix(self.base_frame_link)) @ self._link_matrix(self.flange_link)

    # --- control -----------------------------------------------------------------------------------------
    def command(
        self, q_target: np.ndarray, fingers: float | None = None, dt: float = 1.0 / PHYSICS_HZ
    ) -> None:
        """Move the joint-space PD setpoint toward ``q_target`` (6,), clamped to the joint limits and to the
        UR10's speed limits over ``dt`` seconds; optionally set the finger target (m from the centre)."""
        q_target = np.minimum(np.maximum(q_target, self.arm_limits[:, 0]), self.arm_limits[:, 1])
        limit = ARM_SPEED_LIMITS * dt
        self.q_command = self.q_command + np.minimum(np.maximum(q_target - self.q_command, -limit), limit)
        if fingers is not None:
            self.finger_command = min(max(float(fingers), 0.0), FINGER_OPEN)
        self._apply_commands()

    def _apply_commands(self) -> None:
        """Send the setpoints to the joint motors; a motor whose target has not changed since it was last
        sent keeps it (PyBullet holds motor settings between steps), so it is not sent again."""
        pc, robot, sent = self.client, self.robot, self._sent
        targets = self.q_command.tolist()
        for i, (j, target) in enumerate(zip(self.arm, targets, strict=True)):
            if sent[i] != target:
                p.setJointMotorControl2(
                    robot,
                    j,
                    p.POSITION_CONTROL,
                    targetPosition=target,
                    positionGain=0.3,
                    velocityGain=1.0,
                    force=ARM_EFFORTS[i],
                    maxVelocity=ARM_MAX_VELOCITY[i],
                    physicsClientId=pc,
                )
                sent[i] = target
        if sent[6] != self.finger_command:
            p.setJointMotorControlArray(
                robot,
                self.fingers,
                p.POSITION_CONTROL,
                targetPositions=[self.finger_command] * 2,
                positionGains=[0.05] * 2,
                forces=[20, 20],
                physicsClientId=pc,
            )
            sent[6] = self.finger_command

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)

    def tcp_forward(self, q: np.ndarray) -> np.ndarray:
        """The TCP pose (4, 4) in the world at joint angles ``q`` (6,), from the DH table (no simulation)."""
        return self._world_T_base @ dh_forward_kinematics(q) @ self._flange_T_tcp

    def tcp_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The TCP pose (4, 4) in the world at ``q`` (6,) and its geometric Jacobian (6, 6): rows 0-2 the
        TCP's linear, rows 3-5 its angular velocity per unit joint speed, from the DH frames."""
        frames = [self._world_T_base @ f for f in dh_frames(q)]
        T = frames[-1] @ self._flange_T_tcp
        axes = np.array([f[:3, 2] for f in frames[:6]])  # (6, 3) joint axes
        origins = np.array([f[:3, 3] for f in frames[:6]])  # (6, 3)
        arm = T[:3, 3] - origins  # (6, 3) from each joint's origin to the TCP
        J = np.empty((6, 6))
        for r, (a, b) in enumerate(((1, 2), (2, 0), (0, 1))):  # axis x arm, component r
            J[r] = axes[:, a] * arm[:, b] - axes[:, b] * arm[:, a]
        J[3:] = axes.T
        return T, J

    def ik(self, position, rest: np.ndarray | None = None, tol: float = 1e-5) -> np.ndarray:
        """Joint angles (6,) placing the TCP at ``position`` (3,) with the tool pointing down as at HOME.

        Damped least squares on the DH kinematics and its geometric Jacobian, started from ``rest``
        (default: the current setpoint); it never touches the simulation state, so it can run inside the
        control loop.
        """
        target = np.asarray(position, dtype=float)
        q = np.array(self.q_command if rest is None else rest, dtype=float)
        for _ in range(100):
            T, J = self.tcp_jacobian(q)
            err = np.concatenate([target - T[:3, 3], rotation_error(T[:3, :3], self._tool_down)])
            if np.linalg.norm(err[:3]) < tol and np.linalg.norm(err[3:]) < 1e-4:
                break
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err)
            q = np.minimum(np.maximum(q, self.arm_limits[:, 0]), self.arm_limits[:, 1])
        return q

    # --- grasping ----------------------------------------------------------------------------------------
    def fingers_touch(self, body: Body) -> bool:
        """Whether both fingers are in contact with ``body``."""
        return all(
            p.getContactPoints(self.robot, body.id, linkIndexA=j, physicsClientId=self.client)
            for j in self.fingers
        )

    def grasp(self, body: Body) -> bool:
        """Hold ``body`` once both fingers touch it: a constraint at the current relative pose, created only
        then (the object is never teleported). Returns whether it holds."""
        if self._grasp is not None or not self.fingers_touch(body):
            return False
        tcp_pos, tcp_orn = p.getLinkState(self.robot, self.tcp_link, physicsClientId=self.client)[4:6]
        obj_pos, obj_orn = p.getBasePositionAndOrientation(body.id, physicsClientId=self.client)
        inv_pos, inv_orn = p.invertTransform(tcp_pos, tcp_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        # the tcp link has no inertial offset, so its link frame is the constraint's parent frame
        self._grasp = p.createConstraint(
            self.robot,
            self.tcp_link,
            body.id,
            -1,
            p.JOINT_FIXED,
            [0, 0, 0],
            rel_pos,
            [0, 0, 0],
            rel_orn,
            physicsClientId=self.client,
        )
        p.changeConstraint(self._grasp, maxForce=400, physicsClientId=self.client)
        self.held = body
        return True

    def release(self) -> None:
        if self._grasp is not None:
            p.removeConstraint(self._grasp, physicsClientId=self.client)
        self._grasp, self.held = None, None

    # --- camera ------------------------------------------------------------------------------------------
    def top_down_image(self, size: int, center=(0.75, 0.0), extent: float = 1.0) -> np.ndarray:
        """A top-down RGB image (size, size, 3) uint8 of a square ``extent`` m wide around ``center``
        (TinyRenderer, no GPU); image up is the table's +x."""
        cx, cy = center
        view = p.computeViewMatrix([cx, cy, 2.0], [cx, cy, 0.0], [1, 0, 0], physicsClientId=self.client)
        fov = 2 * math.degrees(math.atan(extent / 2 / 2.0))
        proj = p.computeProjectionMatrixFOV(fov, 1.0, 0.5, 3.0, physicsClientId=self.client)
        _, _, rgba, _, _ = p.getCameraImage(
            size, size, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=self.client
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[:, :, :3]

    def top_down_image_staged(
        self,
        size: int,
        center=(0.75, 0.0),
        extent: float = 1.0,
        staged: list[tuple[Body, np.ndarray, np.ndarray]] | None = None,
    ) -> np.ndarray:
        """``top_down_image`` with the arm drawn at HOME and each (body, position (3,), orientation (4,))
        of ``staged`` drawn at that pose, as the demos' images saw them; the arm's joint states and the
        bodies' poses and velocities are put back right after (no physics step runs in between)."""
        states = p.getJointStates(self.robot, self.arm, physicsClientId=self.client)
        saved = [
            (
                body,
                *p.getBasePositionAndOrientation(body.id, physicsClientId=self.client),
                *p.getBaseVelocity(body.id, physicsClientId=self.client),
            )
            for body, _, _ in staged or []
        ]
        for j, angle in zip(self.arm, HOME, strict=True):
            p.resetJointState(self.robot, j, float(angle), 0.0, physicsClientId=self.client)
        for body, position, orientation in staged or []:
            p.resetBasePositionAndOrientation(body.id, position, orientation, physicsClientId=self.client)
        try:
            return self.top_down_image(size, center, extent)
        finally:
            for j, (angle, velocity, *_) in zip(self.arm, states, strict=True):
                p.resetJointState(self.robot, j, angle, velocity, physicsClientId=self.client)
            for body, position, orientation, linear, angular in saved:
                p.resetBasePositionAndOrientation(body.id, position, orientation, physicsClientId=self.client)
                p.resetBaseVelocity(body.id, linear, angular, physicsClientId=self.client)

    def perspective_image(self, width: int, height: int) -> np.ndarray:
        """An RGB view (height, width, 3) uint8 of the workcell from the front left, for GIFs."""
        view = p.computeViewMatrixFromYawPitchRoll(
            [0.6, 0.0, 0.2], 1.9, 130, -30, 0, 2, physicsClientId=self.client
        )
        proj = p.computeProjectionMatrixFOV(50, width / height, 0.1, 5.0, physicsClientId=self.client)
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=self.client
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)
