"""The UR10 with our two-finger gripper: its joints and limits, the URDF (from the ``example-robot-data``
package, found through ``importlib.metadata``, never downloaded, with the gripper appended at the flange by
the fixed joint ``ft_sensor_joint``) and Universal Robots' DH kinematics. Units: metres, radians.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib.metadata
import math
import os
import shutil
import stat
import tempfile
from contextlib import suppress
from functools import cache
from pathlib import Path

import numpy as np

from cnmp_cli.errors import CnmpError

ARM_JOINTS = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
]
FINGER_JOINTS = ["finger_left_joint", "finger_right_joint"]
# UR10 (CB3) speed limits: 120 deg/s for base and shoulder, 180 deg/s for the others
ARM_SPEED_LIMITS = np.radians([120, 120, 180, 180, 180, 180])
ARM_MAX_VELOCITY = ARM_SPEED_LIMITS.tolist()
ARM_EFFORTS = [330.0, 330.0, 150.0, 54.0, 54.0, 54.0]  # N m, from the URDF
# joint angles with the tool pointing down over the table, in front of the robot
HOME = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])
TABLE_TOP = 0.0
FINGER_OPEN = 0.045  # each finger's travel from the centre, m

GRIPPER_URDF = """
  <link name="gripper_base">
    <inertial><origin xyz="0.03 0 0"/><mass value="0.6"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.0008" iyz="0" izz="0.0008"/></inertial>
    <visual><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.14 0.05"/></geometry>
      <material name="gripper_grey"><color rgba="0.25 0.25 0.28 1"/></material></visual>
    <collision><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.14 0.05"/></geometry></collision>
  </link>
  <joint name="ft_sensor_joint" type="fixed">
    <parent link="ee_link"/><child link="gripper_base"/><origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  {fingers}
  <link name="tcp"><inertial><mass value="0"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="tcp_joint" type="fixed">
    <parent link="gripper_base"/><child link="tcp"/><origin xyz="0.13 0 0"/>
  </joint>
"""
FINGER_URDF = """
  <link name="finger_{side}">
    <inertial><origin xyz="0.05 0 0"/><mass value="0.08"/>
      <inertia ixx="0.00005" ixy="0" ixz="0" iyy="0.00005" iyz="0" izz="0.00005"/></inertial>
    <visual><origin xyz="0.1 {off} 0"/><geometry><box size="0.08 0.012 0.03"/></geometry>
      <material name="finger_{side}_grey"><color rgba="0.6 0.6 0.62 1"/></material></visual>
    <collision><origin xyz="0.1 {off} 0"/><geometry><box size="0.08 0.012 0.03"/></geometry></collision>
  </link>
  <joint name="finger_{side}_joint" type="prismatic">
    <parent link="gripper_base"/><child link="finger_{side}"/><origin xyz="0 0 0"/>
    <axis xyz="0 {sign} 0"/><limit lower="0" upper="{travel}" effort="200" velocity="0.3"/>
  </joint>
"""


@cache
def ur10_share_dir() -> Path:
    """The ``share`` folder of the installed ``example-robot-data`` wheel (holds ur_description/)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise CnmpError("the UR10 model needs the package example-robot-data (pip install -e .)") from exc
    for f in dist.files or []:
        if str(f).endswith("ur_description/urdf/ur10_robot.urdf"):
            urdf = Path(dist.locate_file(f))
            return urdf.parents[4]  # share/ above example-robot-data/robots/ur_description/urdf/
    raise CnmpError("example-robot-data has no ur_description/urdf/ur10_robot.urdf")


@cache
def robot_urdf() -> Path:
    """The UR10 URDF with our gripper appended, in a private temporary folder (mode 0700) named after the
    user id and the text's hash: every process, parallel workers and killed ones included, shares one
    file per version instead of leaving a folder each. A file there that differs from the text is
    written again, atomically; a folder there that is not this user's own private one is never used (a
    fresh folder of this process's, removed at exit, instead)."""
    share = ur10_share_dir()
    text = (share / "example-robot-data/robots/ur_description/urdf/ur10_robot.urdf").read_text()
    text = text.replace("package://", f"{share}/")  # meshes by absolute path: the URDF is written elsewhere
    fingers = "".join(
        FINGER_URDF.format(side=side, sign=sign, off=0.006 * sign, travel=FINGER_OPEN)
        for side, sign in (("left", 1), ("right", -1))
    )
    text = text.replace("</robot>", GRIPPER_URDF.format(fingers=fingers) + "\n</robot>")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / f"cnmp-urdf-{os.getuid()}-{digest}"
    with suppress(FileExistsError):
        folder.mkdir(mode=0o700)
    info = os.lstat(folder)
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o077:
        folder = Path(tempfile.mkdtemp(prefix="cnmp-urdf-"))
        owner = os.getpid()
        atexit.register(lambda: os.getpid() == owner and shutil.rmtree(folder, ignore_errors=True))
    path = folder / "ur10_gripper.urdf"
    if not path.is_file() or path.read_text() != text:
        handle, partial = tempfile.mkstemp(dir=folder, suffix=".partial")
        try:
            with os.fdopen(handle, "w") as fh:
                fh.write(text)
            os.replace(partial, path)
        finally:
            Path(partial).unlink(missing_ok=True)
    return path


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """A small-angle rotation vector (3,) taking ``current`` (3, 3) to ``target`` (3, 3): half the sum of
    the cross products of their columns, the axial vector of ``target current^T - current target^T``."""
    s = target @ current.T - current @ target.T
    return 0.5 * np.array([s[2, 1], s[0, 2], s[1, 0]])


DH_D = (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
DH_A = (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """The frames (4, 4) of UR's base and of links 1..6 (the flange last) in UR's base frame, from
    Universal Robots' UR10 (CB3) DH table; joint ``i`` turns about the z axis of frame ``i - 1``."""
    frames = [np.eye(4)]
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        link = np.array(
            [
                [ct, -st * ca, st * sa, DH_A[i] * ct],
                [st, ct * ca, -ct * sa, DH_A[i] * st],
                [0.0, sa, ca, DH_D[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        frames.append(frames[-1] @ link)
    return frames


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """The flange pose (4, 4) in UR's base frame from the UR10 (CB3) DH table."""
    return dh_frames(q)[-1]
