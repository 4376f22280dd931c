"""cnmp reproduce: each metric pinned on a hand-made case, the baselines on toy data, and the whole thing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cnmp_cli.baselines import DMPBaseline, GMRBaseline, ProMPBaseline, promp_overlap
from cnmp_cli.data.tasks import Obstacle2D, Rooms
from cnmp_cli.errors import CnmpError
from cnmp_cli.record import record
from cnmp_cli.reproduce import (
    EXPERIMENTS,
    avoids_obstacle,
    avoids_walls,
    distance_to_nearest_demo,
    joint_errors_deg,
    reproduce,
    room_of,
    visual_scene,
)
from tests.conftest import run_cli

T = np.linspace(0.0, 1.0, 301)  # holds t = 0.5, where the obstacle is widest


def test_a_path_through_the_obstacle_collides_and_one_around_it_does_not():
    straight = np.stack([T, np.zeros_like(T)], 1)
    assert not avoids_obstacle(straight)
    around = np.stack([T, 0.45 * np.exp(-(((T - 0.5) / 0.3) ** 2))], 1)
    assert avoids_obstacle(around)
    grazing = np.stack([T, np.full_like(T, Obstacle2D.RADIUS)], 1)  # touches the top of the circle
    assert not avoids_obstacle(grazing)


def test_distance_to_the_nearest_demo_is_that_of_the_closest_one():
    a, b = np.zeros((50, 2)), np.ones((50, 2))
    path = a + np.array([0.3, 0.4])  # 0.5 from a everywhere, farther from b
    assert distance_to_nearest_demo(path, [b, a]) == pytest.approx(0.5)


def test_joint_error_of_a_known_offset_in_degrees():
    truth = np.random.default_rng(0).normal(size=(100, 6))
    offset = np.zeros(6)
    offset[2] = math.radians(1.5)
    offset[4] = -math.radians(0.25)
    errors = joint_errors_deg(truth + offset, truth)
    np.testing.assert_allclose(errors, [0, 0, 1.5, 0, 0.25, 0], atol=1e-9)


def test_a_recorded_room_is_regenerated_exactly_and_a_path_through_a_wall_collides(tmp_path):
    demos = record("rooms", tmp_path / "rooms.h5", n_demos=3, n_valid=2, seed=7).path
    from cnmp_cli import load_demos

    for d in load_demos(demos).demos:
        room = room_of(7, int(d.name.split("_")[1]), d.num_samples)
        np.testing.assert_array_equal(Rooms.render(room), d.obs["image"][0])
        assert avoids_walls(np.hstack([d.obs["x"], d.obs["y"]]), room)
        assert not avoids_walls(np.stack([T, np.full_like(T, 0.02)], 1), room)  # along the floor wall


@pytest.mark.parametrize("seed", [1000, 1003])
def test_the_visual_scene_reproduce_conditions_on_is_the_one_execute_builds(seed):
    from cnmp_cli.sim.tasks import Visual

    task = Visual()
    try:
        episode = task.start_episode(np.random.default_rng(seed), None, {})
        room, target = visual_scene(seed)
        np.testing.assert_allclose(target, episode.target)
        assert episode.settings["room"] == room.tolist()
        other_room, other_target = visual_scene(seed + 1)
        assert np.linalg.norm(other_target - target) > 0 or other_room.tolist() != room.tolist()
    finally:
        task.close()


def test_the_promp_has_the_thesis_basis_width():
    overlap = promp_overlap(31, 0.05)
    h = -1.0 / (8 * 31**2 * math.log(overlap))  # the package's width formula
    assert h == pytest.approx(0.05**2)
    promp = ProMPBaseline([T, T], [np.sin(T)[:, None], np.sin(T)[:, None] + 0.1]).promp
    assert promp.overlap == pytest.approx(overlap)
    act = promp._rbfs_1d_sequence(T, normalize=False)
    centre = np.argmax(act[15])  # basis 15 sits at t = 0.5 and falls to exp(-1/2) at one sigma
    assert T[centre] == pytest.approx(0.5, abs=0.005)
    assert np.interp(0.55, T, act[15]) == pytest.approx(math.exp(-0.5), abs=0.01)


def _two_modes(n: int = 6) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [(1 if i % 2 else -1) * (np.sin(np.pi * T) + rng.uniform(-0.1, 0.1))[:, None] for i in range(n)]


def test_promp_passes_through_its_condition_and_gmr_keeps_to_the_conditioned_mode():
    demos = _two_modes()
    promp = ProMPBaseline([T] * len(demos), demos)
    mean, std = promp.predict([(0.3, np.array([0.7]), np.ones(1))], T)
    assert np.interp(0.3, T, mean[:, 0]) == pytest.approx(0.7, abs=0.01)
    assert np.interp(0.3, T, std[:, 0]) < 0.01
    gmr = GMRBaseline([T] * len(demos), demos, n_components=2)
    y = gmr.predict([(0.25, np.array([0.7]), np.ones(1))], T)[:, 0]
    assert y[150] > 0.8  # the upper mode at the middle, not the average of both (0)
    assert promp.predict([(0.25, np.array([0.7]), np.ones(1))], T)[0][150, 0] > 0.5


def test_the_dmp_goes_from_its_start_to_its_goal():
    demos = _two_modes()
    dmp = DMPBaseline([T] * len(demos), demos)
    y = dmp.predict(np.array([0.2]), np.array([-0.3]), T)
    assert y[0, 0] == pytest.approx(0.2, abs=1e-6)
    assert y[-1, 0] == pytest.approx(-0.3, abs=0.02)


def test_an_unknown_experiment_is_one_clear_error(tmp_path):
    with pytest.raises(CnmpError, match="unknown experiment 'obstacle3d'"):
        reproduce(["obstacle3d"], tmp_path)
    proc = run_cli("reproduce", "obstacle3d", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "expected all or one of obstacle2d" in proc.stderr


@pytest.mark.slow
def test_reproduce_all_quick_writes_every_report_with_its_tables_and_figures(tmp_path):
    proc = run_cli("reproduce", "all", "--quick", "--out", str(tmp_path), timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = (tmp_path / "README.md").read_text()
    for name in EXPERIMENTS:
        report = (tmp_path / name / "report.md").read_text()
        assert "| --- |" in report, name
        pngs = list((tmp_path / name).glob("*.png"))
        assert pngs and all(p.stat().st_size > 10_000 for p in pngs), name
        for png in pngs:
            assert f"({png.name})" in report, (name, png.name)
        assert f"]({name}/report.md)" in summary, name
        assert json.loads((tmp_path / name / "results.json").read_text())["summary"], name
    rows = [line for line in summary.splitlines() if line.startswith("| [")]
    assert len(rows) >= len(EXPERIMENTS)


def test_a_corrupt_summary_is_one_clear_error_before_any_work(tmp_path):
    (tmp_path / "summary.json").write_text("{not json")
    proc = run_cli("reproduce", "tanh-blend", "--quick", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert (
        "summary.json: not a summary written by cnmp reproduce" in proc.stderr
        and "Traceback" not in proc.stderr
    )
    assert not (tmp_path / "tanh-blend").exists()
