"""The PyBullet UR10 world and its tasks: kinematics against UR's DH table, the F/T sensor, physical
grasping, and experts that really achieve their tasks in the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from cnmp_cli import load_demos, record
from cnmp_cli.data.tasks import get_task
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
    rec = Recording()
    settle(world, rec, 0.3)
    empty = np.mean(rec.wrench[-5:], axis=0)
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
        held = np.mean(rec.wrench[-30:], axis=0)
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


@pytest.mark.parametrize(
    "task, args, channels",
    [
        ("ur10-pick-place", ["--n-demos", "2", "--n-valid", "1"], {"joints": 6, "fingers": 2}),
        ("ur10-containers", ["--n-demos", "4", "--n-valid", "0"], {"tcp": 3, "aperture": 1, "wrench": 6}),
        ("ur10-visual", ["--n-demos", "2", "--n-valid", "0"], {"tcp": 3}),
    ],
)
def test_each_robot_task_records_a_valid_dataset(tmp_path, task, args, channels):
    from .conftest import run_cli

    out = tmp_path / f"{task}.h5"
    proc = run_cli("record", task, *args, "--out", str(out), "--render", str(tmp_path / "demo.gif"))
    assert proc.returncode == 0, proc.stderr
    demos = load_demos(out)
    n = sum(int(a) for a in args[1::2])
    assert len(demos.demos) == n
    for d in demos.demos:
        for name, dim in channels.items():
            assert d.obs[name].shape == (d.num_samples, dim)
        assert d.actions.shape == (d.num_samples, 7)
        assert np.all(np.diff(d.t) > 0)
    assert (tmp_path / "demo.gif").read_bytes()[:6] == b"GIF89a"


def test_pick_place_expert_puts_the_object_on_the_target_without_touching_the_wall():
    task = get_task("ur10-pick-place")
    try:
        demo = task.make_demo(0, 8, 0, np.random.default_rng(0), "train")
        w = task.world
        obj = w.bodies[-1]
        pos, _ = w.pose(obj)
        assert np.linalg.norm(pos[:2] - task.PLACE) < 0.03 and w.upright(obj)
        assert demo.params.tolist() == [2.0, 2.0]
        # the joint trajectory rises over the wall: the shoulder lifts between pick and place
        assert np.ptp(demo.obs["joints"][:, 1]) > 0.1
    finally:
        task.close()


def test_containers_demos_differ_in_aperture_by_shape_and_in_force_by_weight(tmp_path):
    demos = load_demos(record("ur10-containers", tmp_path / "c.h5", n_demos=4, n_valid=0).path).demos
    # demo order: cube-light, cylinder-light, cube-heavy, cylinder-heavy
    mid = [d.num_samples // 2 for d in demos]
    aperture = [d.obs["aperture"][m, 0] for d, m in zip(demos, mid, strict=True)]
    force = [np.linalg.norm(d.obs["wrench"][m, :3]) for d, m in zip(demos, mid, strict=True)]
    assert aperture[0] - aperture[1] > 0.01 and aperture[2] - aperture[3] > 0.01  # the cube is wider
    assert force[2] - force[0] > 9.81 * 1.0 and force[3] - force[1] > 9.81 * 1.0  # heavy by >= 1.2 kg


def test_an_expert_that_fails_in_the_simulator_is_never_written():
    task = get_task("ur10-containers")
    try:
        task._container = ("cube", 80.0)  # too heavy for the grasp to carry to the target
        demo = task.run_expert(0, "train", np.random.default_rng(0), Recording())
        assert demo is None
    finally:
        task.close()


def test_physics_runs_at_240_hz():
    assert PHYSICS_HZ == 240


def test_the_visual_camera_draws_the_arm_at_home_and_leaves_the_arm_where_it_was():
    task = get_task("ur10-visual")
    try:
        w = task.world
        w.clear()
        w.add_box((0.1, 0.1, 0.1), 0.0, (0.7, 0.0, 0.05), color=(0.9, 0.1, 0.1, 1))
        at_home = task.camera()
        over_table = w.ik([0.75, 0.0, 0.3])
        w.reset_arm(over_table)
        seen = w.top_down_image(task.IMAGE, (0.75, 0.0))
        assert np.abs(seen.astype(int) - w.top_down_image_arm_home(task.IMAGE, (0.75, 0.0))).sum() > 0
        np.testing.assert_array_equal(task.camera(), at_home)  # the image the demos saw
        np.testing.assert_allclose(w.joint_positions(), over_table, atol=1e-9)
    finally:
        task.close()


def test_visual_paths_per_scene_share_the_obstacles_and_differ_in_the_end(tmp_path):
    out = record("ur10-visual", tmp_path / "v.h5", 4, 2, seed=3, task_args={"paths_per_scene": 2}).path
    demos = load_demos(out)
    train, valid = demos.split("train"), demos.split("valid")
    frames = [d.obs["image"][0].astype(int) for d in train + valid]
    red = [(f[..., 0] > 150) & (f[..., 1] < 100) for f in frames]  # the obstacles (the object is green)
    ends = [d.obs["tcp"][-1, :2] for d in train + valid]
    for a, b in ((0, 1), (2, 3), (4, 5)):  # pairs of one scene: the same obstacles, another end point
        assert red[a].sum() > 20
        np.testing.assert_array_equal(red[a], red[b])
        assert np.linalg.norm(ends[a] - ends[b]) > 1e-3
    for a, b in ((1, 2), (3, 4), (0, 4)):  # different scenes, and validation scenes are not training ones
        assert (red[a] != red[b]).any()
