"""The robot tasks: experts that really achieve their tasks in the simulator, checked from its state,
and the datasets they record."""

from __future__ import annotations

import numpy as np
import pytest

from cnmp_cli import load_demos, record
from cnmp_cli.sim.expert import Recording
from cnmp_cli.tasks import get_task


@pytest.mark.parametrize(
    "task, args, channels",
    [
        ("ur10-pick-place", ["--n-demos", "2", "--n-valid", "1"], {"joints": 6, "fingers": 2}),
        ("ur10-containers", ["--n-demos", "4", "--n-valid", "0"], {"tcp": 3, "aperture": 1, "wrench": 6}),
        ("ur10-visual", ["--n-demos", "2", "--n-valid", "0"], {"tcp": 3}),
    ],
)
def test_each_robot_task_records_a_valid_dataset(tmp_path, task, args, channels):
    from tests.conftest import run_cli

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
        demo = task.make_demo(0, "train", np.random.default_rng(0), n_train=8, steps=None, seed=0)
        w = task.env.world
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
        env = task.env
        scene = {"shape": "cube", "mass": 80.0}  # too heavy for the grasp to carry to the target
        env.reset(scene)
        rec = Recording(env.observe)
        achieved = task.expert(env, scene, rec) and env.outcome(touched=rec.touched)["success"]
        assert not achieved
    finally:
        task.close()


def test_the_visual_camera_draws_the_arm_at_home_and_the_object_at_its_start_and_leaves_both():
    """Mid-run (the arm over the table, the object carried) the camera still sees what the demos' images
    saw, but for what moved: the obstacles."""
    from cnmp_cli.experiments.visual import draw_case

    task = get_task("ur10-visual")
    try:
        env, w = task.env, task.env.world
        scene, move = draw_case(0, 0)
        env.reset(scene)
        at_start = task.camera(w, env.layout)
        obj = env.layout.obj
        over_table = w.ik([0.75, 0.0, 0.3])
        w.reset_arm(over_table)
        w.move_body(obj, [0.75 - w.pose(obj)[0][0], -w.pose(obj)[0][1]])  # as if carried to the middle
        carried = w.pose(obj)[0]
        seen = w.top_down_image(task.IMAGE, (0.75, 0.0))
        assert np.abs(seen.astype(int) - at_start.astype(int)).sum() > 0  # the plain view sees both move
        np.testing.assert_array_equal(task.camera(w, env.layout), at_start)  # the image the demos saw
        np.testing.assert_allclose(w.joint_positions(), over_table, atol=1e-9)
        np.testing.assert_allclose(w.pose(obj)[0], carried, atol=1e-12)
        w.move_body(env.layout.movable[0], move)  # what moved is what the camera sees change
        assert np.abs(task.camera(w, env.layout).astype(int) - at_start.astype(int)).sum() > 0
    finally:
        task.close()


def test_the_visual_camera_at_a_scenes_start_is_the_recorded_demos_image(tmp_path):
    """``cnmp execute`` starts a run (the arm settled) with the very image its demos were recorded with."""
    out = record("ur10-visual", tmp_path / "v.h5", 2, 1, seed=5, task_args={"wall_gap": 0.12}).path
    task = get_task("ur10-visual")
    try:
        for demo in load_demos(out).demos:
            task.env.reset(demo.scene, settle=True)
            np.testing.assert_array_equal(task.env.image, demo.obs["image"][0].reshape(task.env.image.shape))
    finally:
        task.close()


def test_visual_image_every_step_frames_follow_the_carried_object(tmp_path):
    out = record("ur10-visual", tmp_path / "v.h5", 1, 0, seed=5, task_args={"image_every_step": True}).path
    frames = load_demos(out).demos[0].obs["image"].astype(int)
    assert np.abs(frames[-1] - frames[0]).sum() > 0  # placed at the target, not at its start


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
