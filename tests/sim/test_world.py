"""The PyBullet UR10 world: kinematics against UR's DH table, speed limits, the F/T sensor, physical
grasping."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cnmp_cli.sim import pybullet as p
from cnmp_cli.sim.expert import Recording, move, settle
from cnmp_cli.sim.world import ARM_SPEED_LIMITS, FINGER_OPEN, HOME, PHYSICS_HZ, World, dh_forward_kinematics


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def test_ur10_loads_with_six_revolute_arm_joints_and_urdf_limits(world):
    types = [p.getJointInfo(world.robot, j, physicsClientId=world.client)[2] for j in world.arm]
    assert types == [p.JOINT_REVOLUTE] * 6
    assert np.allclose(world.arm_limits[2], [-np.pi, np.pi], atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_forward_kinematics_match_the_ur10_dh_table_within_a_millimetre(world, seed):
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, 6)
    world.reset_arm(q)
    assert np.linalg.norm(world.flange_in_base()[:3, 3] - dh_forward_kinematics(q)[:3, 3]) < 1e-3
    world.reset_arm(HOME)


def test_commanded_motion_respects_the_ur10_speed_limits(world):
    world.reset_arm(HOME)
    far = HOME + np.array([1.0, -0.5, 0.8, 1.0, 1.0, 1.0])
    speeds = []
    for _ in range(60):
        world.command(far)
        world.step()
        speeds.append(np.abs(world.joint_velocities()))
    assert np.all(np.max(speeds, axis=0) <= ARM_SPEED_LIMITS * 1.05)
    assert np.max(speeds, axis=0)[0] > 0.5 * ARM_SPEED_LIMITS[0]  # it did move fast
    world.reset_arm(HOME)


def pick_up(world: World, mass: float):
    box = world.add_box((0.05, 0.05, 0.08), mass, (0.7, 0.1, 0.04))
    world.step(50)
    rec = Recording(lambda: {"wrench": world.wrench()})
    settle(world, rec, 0.3)
    empty = np.mean(rec.channel("wrench")[-5:], axis=0)
    above = world.ik([0.7, 0.1, 0.25])
    move(world, above, rec)
    move(world, world.ik([0.7, 0.1, 0.06], rest=above), rec)
    move(world, world.q_command.copy(), rec, 0.8, fingers=0.0, hold_for=box)
    move(world, above, rec)
    settle(world, rec, 1.5)
    return box, rec, empty


@pytest.mark.parametrize("mass", [1.0, 2.0])
def test_ft_sensor_reads_a_held_mass_within_five_percent(mass):
    w = World()
    try:
        box, rec, empty = pick_up(w, mass)
        held = np.mean(rec.channel("wrench")[-30:], axis=0)
        measured = (np.linalg.norm(held[:3]) - np.linalg.norm(empty[:3])) / 9.81
        assert measured == pytest.approx(mass, rel=0.05)
    finally:
        w.close()


def test_a_grasped_object_lifts_with_the_hand_and_falls_when_released():
    w = World()
    try:
        box, rec, _ = pick_up(w, 0.5)
        assert w.held is box
        assert w.pose(box)[0][2] > 0.15
        assert w.finger_positions().min() > 0.02  # the fingers stopped at the box's faces
        w.release()
        move(w, w.q_command.copy(), rec, 0.5, fingers=FINGER_OPEN)
        settle(w, rec, 1.0)
        assert w.pose(box)[0][2] == pytest.approx(0.04, abs=0.01)
    finally:
        w.close()


def test_a_grasp_needs_both_fingers_on_the_object():
    w = World()
    try:
        box = w.add_box((0.05, 0.05, 0.08), 0.5, (0.7, 0.1, 0.04))
        w.step(50)
        assert not w.grasp(box)  # the hand is far away: no constraint is made
        assert w.held is None
    finally:
        w.close()


def test_physics_runs_at_240_hz():
    assert PHYSICS_HZ == 240


def test_every_process_shares_one_urdf_file_and_a_changed_one_is_written_again(tmp_path):
    code = "from cnmp_cli.sim.world import World, robot_urdf; World().close(); print(robot_urdf())"
    env = {
        **os.environ,
        "TMPDIR": str(tmp_path),
    }  # its own temporary folder: other tests' file is never touched

    def urdf_of_a_new_process() -> Path:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
        )
        return Path(out.stdout.strip().splitlines()[-1])

    paths = [urdf_of_a_new_process() for _ in range(2)]  # two processes: the same file, left for the next
    urdf = paths[0]
    assert paths[1] == urdf and urdf.name == "ur10_gripper.urdf" and "<robot" in urdf.read_text()
    assert [f.name for f in urdf.parent.iterdir()] == [urdf.name]  # no partial file left behind
    good = urdf.read_text()
    assert urdf.parent.parent == tmp_path and urdf.parent.stat().st_mode & 0o777 == 0o700
    urdf.write_text("<robot name='tampered'/>")
    assert urdf_of_a_new_process() == urdf and urdf.read_text() == good
    urdf.parent.chmod(0o777)  # a folder that others may write is never used: a private one of its own
    other = urdf_of_a_new_process()
    assert other.parent.parent == tmp_path and other.parent != urdf.parent  # its own, removed at its exit
    assert other.parent.name.startswith("cnmp-urdf-") and not other.parent.exists()
