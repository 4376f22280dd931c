"""The experiments' protocol: conditions and test draws that measure what their labels say."""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from cnmp_cli import load_demos
from cnmp_cli.experiments.obstacle2d import between_modes, mode_gap, random_conditions
from cnmp_cli.experiments.report import cnmp_words
from cnmp_cli.predict import Ensemble, Predictor
from cnmp_cli.tasks.synthetic import Obstacle2D


def test_obstacle2d_random_conditions_are_uniform_between_the_demos_and_outside_the_obstacle(obstacle_file):
    demos = load_demos(obstacle_file)
    t = np.linspace(0.0, 1.0, 300)
    paths = [
        np.stack([np.interp(t, d.phase(), d.sm(demos.sm_channels)[:, k]) for k in range(2)], 1)
        for d in demos.split("train")
    ]
    conditions, drawn = random_conditions(paths, t, 400, seed=0)
    assert len(conditions) == 400 and drawn > 400  # some draws fell inside the obstacle and were redrawn
    stacked = np.stack(paths)
    times = np.array([tc for tc, _ in conditions])
    assert times.min() < 0.05 and times.max() > 0.95 and abs(np.median(times) - 0.5) < 0.1
    for tc, (x, y) in conditions:
        low, high = np.interp(tc, t, stacked[:, :, 1].min(0)), np.interp(tc, t, stacked[:, :, 1].max(0))
        assert low <= y <= high
        assert Obstacle2D.clearance(np.array([[x, y]])) > 0
    # not points of demos: most conditions lie away from every demo at their t
    gaps = [min(abs(y - np.interp(tc, t, p[:, 1])) for p in paths) for tc, (_, y) in conditions]
    assert np.median(gaps) > 0.03
    assert random_conditions(paths, t, 50, seed=0)[0][0][0] == conditions[0][0]  # seeded


def test_a_condition_between_the_modes_lies_above_every_lower_demo_and_below_every_upper_one(obstacle_file):
    demos = load_demos(obstacle_file)
    t = np.linspace(0.0, 1.0, 300)
    train = demos.split("train")
    paths = [
        np.stack([np.interp(t, d.phase(), d.sm(demos.sm_channels)[:, k]) for k in range(2)], 1) for d in train
    ]
    sides = [d.scene["side"] for d in train]
    assert sorted(set(sides)) == ["above", "below"]
    for tc in (0.0, 0.2, 0.5, 1.0):
        top_of_lower = max(
            np.interp(tc, t, p[:, 1]) for p, s in zip(paths, sides, strict=True) if s == "below"
        )
        bottom_of_upper = min(
            np.interp(tc, t, p[:, 1]) for p, s in zip(paths, sides, strict=True) if s == "above"
        )
        assert mode_gap(tc, paths, sides, t) == pytest.approx((top_of_lower, bottom_of_upper))
        assert between_modes(tc, (top_of_lower + bottom_of_upper) / 2, paths, sides, t)
        assert not between_modes(tc, top_of_lower - 0.01, paths, sides, t)  # on a lower demo's side
        assert not between_modes(tc, bottom_of_upper + 0.01, paths, sides, t)
    assert not between_modes(0.5, 0.0, paths, ["below"] * len(paths), t)  # one mode: no gap
    assert mode_gap(0.5, paths, ["below"] * len(paths), t) is None


def test_the_obstacle2d_cnmp_avoids_the_obstacle_at_both_figure_7_2_conditions(trained_run):
    from cnmp_cli.experiments.metrics import avoids_obstacle
    from cnmp_cli.predict import Observation, Predictor

    predictor = Predictor.load(trained_run.run_dir)
    t = np.linspace(0.0, 1.0, 300)
    for tc, (x, y) in ((0.2, (0.2, -0.37)), (1.0, (1.0, 0.13))):  # intermediate and end (Figure 7.2)
        mean = predictor.predict([Observation(tc, {"x": np.array([x]), "y": np.array([y])})], t).mean
        assert avoids_obstacle(mean), (tc, x, y)
        assert abs(np.interp(tc, t, mean[:, 1]) - y) < 0.04  # through its condition: 1.2-2.6 cm, seeds 0-2


def test_visual_test_cases_move_an_obstacle_into_the_way_ahead_leaving_a_way_through():
    from cnmp_cli.experiments.visual import MOVE_M, VALID_STREAM, draw_case, fair_moved_room, moved_room
    from cnmp_cli.tasks import geometry
    from cnmp_cli.tasks.visual import Visual

    phase = np.linspace(0, 1, Visual.PATH_POINTS)
    for i in range(30):
        scene, (dx, dy) = draw_case(0, i)
        assert dx == 0.0 and MOVE_M[0] <= abs(dy) <= MOVE_M[1]
        room = moved_room(scene["room"], dy)
        old_path = geometry.room_path(scene["room"], scene["y_start"], scene["y_end"], phase)
        assert geometry.room_clearance(old_path, scene["room"]) >= geometry.ROOM_CLEARANCE
        assert geometry.room_clearance(old_path, room) < 0  # the old way runs into the moved obstacle ...
        assert fair_moved_room(room)  # ... into a fair room
        path = geometry.room_path(room, scene["y_start"], scene["y_end"], phase)
        assert geometry.room_clearance(path, room) >= geometry.ROOM_CLEARANCE  # a path around it exists
    assert draw_case(0, 3) == draw_case(0, 3) and draw_case(0, 3) != draw_case(1, 3)  # a fixed sequence
    # validation cases (for choosing settings) are a sequence of their own
    assert all(draw_case(s, 3, VALID_STREAM) != draw_case(k, 3) for s in range(3) for k in range(3))
    rng = np.random.default_rng(0)  # every training room is a fair one: the rule is no stricter
    assert all(fair_moved_room(geometry.draw_room(rng)) for _ in range(200))


def test_a_visual_test_case_draws_a_bounded_number_of_scenes(monkeypatch):
    from cnmp_cli.experiments import visual

    monkeypatch.setattr(visual, "fair_moved_room", lambda room: False)  # no move is ever fair
    monkeypatch.setattr(visual, "CASE_SCENES", 3)
    with pytest.raises(RuntimeError, match="test case 4 of seed 1: no fair blocking move in 3 scenes"):
        visual.draw_case(1, 4)


def test_a_case_counts_only_a_touch_of_the_moved_obstacle_after_its_move():
    """The §7.3 keep rule: the blind run touched the moved obstacle (not another body), later than the
    moment the move may have put the obstacle onto the arm."""
    from types import SimpleNamespace

    from cnmp_cli.experiments.visual import MOVED, ONTO_ARM_S, touched_moved
    from cnmp_cli.sim.expert import CONTROL_HZ

    def run(watch: dict, moved_at: int | None):
        perts = [] if moved_at is None else [SimpleNamespace(applied_at_tick=moved_at)]
        return SimpleNamespace(outcome={"touched_watch": watch}, perturbations=perts)

    late = int(100 + 2 * ONTO_ARM_S * CONTROL_HZ)
    assert touched_moved(run({str(MOVED): late}, 100))
    assert not touched_moved(run({str(MOVED): 101}, 100))  # the move put it onto the arm
    assert not touched_moved(run({str(MOVED + 1): late}, 100))  # another obstacle
    assert not touched_moved(run({str(MOVED): late}, None))  # nothing moved
    assert not touched_moved(run({}, 100))


def test_an_unseen_obstacle_move_keeps_the_camera_image_and_a_seen_one_renders_it_again():
    """The §7.3 counterfactual: the obstacle moves in the world either way; only a seen move re-renders."""
    from cnmp_cli.experiments.visual import MOVED, draw_case
    from cnmp_cli.sim.env import Perturbation
    from cnmp_cli.tasks import get_task

    task = get_task("ur10-visual")
    try:
        env = task.env
        scene, move = draw_case(0, 0)
        env.reset(scene, settle=True)
        body = env.layout.movable[MOVED]
        image, before = env.image, env.world.pose(body)[0]
        env.perturb(Perturbation("obstacle", move, 0.3, seen=False))
        assert env.image is image and np.allclose(env.world.pose(body)[0][:2] - before[:2], move)
        env.perturb(Perturbation("obstacle", [-v for v in move], 0.3))
        assert np.allclose(env.world.pose(body)[0], before)
        assert np.abs(env.image.astype(int) - image.astype(int)).max() == 0  # back where it was: same view
        env.perturb(Perturbation("obstacle", move, 0.3))
        assert np.abs(env.image.astype(int) - image.astype(int)).sum() > 0  # re-rendered with the move
        # the touch of a watched body is recorded per body, with its first tick
        hand = env.world.tcp_pose()[0]
        env.world.move_body(body, hand[:2] - env.world.pose(body)[0][:2])
        env.act({"tcp": hand, "gripper": np.array([0.0])})
        assert env.touched and str(MOVED) in env.outcome()["touched_watch"]
    finally:
        task.close()


def test_moved_cases_adapt_all_runs_every_drawn_case_adapted_with_the_experts_verdict(tmp_path):
    """studies/visual/moved_validation.py --adapt-all: every drawn case runs adapted, each with the
    expert's verdict on its moved scene, and the kept cases are still those whose blind run touched."""
    from functools import partial

    from cnmp_cli import compose_config, record, train
    from cnmp_cli.execute import evaluate
    from cnmp_cli.experiments.visual import VALID_STREAM, moved_cases, place_height, touched_moved
    from cnmp_cli.predict import Predictor

    path = record("ur10-visual", tmp_path / "v.h5", 6, 1, seed=0, task_args={"wall_gap": 0.12}).path
    overrides = [f"task.dataset={path}", f"run_dir={tmp_path / 'runs'}", "trainer.steps=100"]
    cfg, raw = compose_config(["task=ur10-visual", *overrides])
    predictor = Predictor.load(train(cfg, raw, overrides).run_dir)
    run_episodes = partial(evaluate, predictor, "ur10-visual")
    place_z = place_height(load_demos(path))
    cases, kept = moved_cases(run_episodes, 0, place_z, 5, 2, 2, VALID_STREAM, adapt_all=True)
    assert [c["case"] for c in cases] == [0, 1]  # fewer kept than wanted: every case up to most is drawn
    assert all("adapted" in c and isinstance(c["expert_achieves_moved"], bool) for c in cases)
    assert kept == [c["case"] for c in cases if touched_moved(c["blind"]) and c["expert_achieves_moved"]]
    assert all(c["adapted"].perturbations[0].seen and not c["blind"].perturbations[0].seen for c in cases)


def test_a_report_names_the_cnmp_it_ran_an_ensemble_or_a_given_runs_one_model(trained_run):
    one = Predictor.load(trained_run.run_dir)
    words = cnmp_words(Ensemble([one, one]), "docs/sweeps/page.md")
    assert words.startswith("an ensemble of 2 CNMPs") and "docs/sweeps/page.md" in words
    assert cnmp_words(one, "docs/sweeps/page.md").startswith("the given run's model (one CNMP")


def test_visual_placement_agreement_correlates_the_seeds_still_errors_and_refuses_mixed_studies(tmp_path):
    """studies/visual/placement_agreement.py: per seed the median still placement error; per pair of
    training seeds the correlation over the cases both drew; other protocols are one line, exit code 2."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script, repo = ["-m", "studies.visual.placement_agreement"], Path(__file__).parents[2]
    off = {0: [0.01, 0.02, 0.03, 0.04], 1: [0.02, 0.04, 0.06, 0.08, 0.5], 2: [0.04, 0.03, 0.02, 0.01]}
    paths = []
    for seed, errors in off.items():
        cases = [{"case": i, "still": {"placement_error_m": e}} for i, e in enumerate(errors)]
        path = tmp_path / f"seed-{seed}.json"
        path.write_text(json.dumps({"train_seed": seed, "protocol": {"most": 200}, "cases": cases}))
        paths.append(str(path))
    proc = subprocess.run([sys.executable, *script, *paths], capture_output=True, text=True, cwd=repo)
    assert proc.returncode == 0, proc.stderr
    assert "(training seed 1): 5 cases, still placed off median 6.00 cm" in proc.stdout
    assert "training seeds 0 and 1 (4 cases every seed drew): correlation 1.00" in proc.stdout
    assert "training seeds 0 and 2 (4 cases every seed drew): correlation -1.00" in proc.stdout
    other = json.loads(Path(paths[2]).read_text()) | {"protocol": {"most": 120}}
    Path(paths[2]).write_text(json.dumps(other))
    proc = subprocess.run([sys.executable, *script, *paths], capture_output=True, text=True, cwd=repo)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "different protocols" in proc.stderr


def test_obstacle2d_conditions_draws_n_validation_conditions_lists_the_misses_and_refuses_a_bad_n(
    trained_run, obstacle_file, tmp_path
):
    """studies/obstacle2d/conditions.py: --conditions N draws N from the validation stream, --misses lists
    each run's colliding conditions (as many as the table's avoided count leaves), a bad N is one line."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    sweep = tmp_path / "sweep.csv"
    sweep.write_text(
        "job,overrides,best_val_mae,best_step,wall_s,run_dir\n"
        f"0,task=obstacle2d trainer.seed=0,{trained_run.best_val_mae},1,1.0,{trained_run.run_dir}\n"
    )
    head = [sys.executable, "-m", "studies.obstacle2d.conditions", str(obstacle_file)]
    args = [*head, "--conditions", "40", "--misses", "--sweep", str(sweep)]
    out = subprocess.run(args, capture_output=True, text=True, check=True, cwd=repo).stdout
    assert out.startswith("40 conditions drawn with seed 1000")
    avoided = int(out.split("| `(task defaults)` (1 seeds) | ")[1].split(" ")[0])
    listed = [line for line in out.splitlines() if line.startswith("- t ")]
    assert f"{trained_run.run_dir}: {40 - avoided} of 40 collide" in out and len(listed) == 40 - avoided
    # --last: each run's final weights, as a copy of the run whose model is its last checkpoint gives
    final = tmp_path / "final"
    shutil.copytree(trained_run.run_dir, final)
    for suffix in (".safetensors", ".json"):
        (final / f"last{suffix}").replace(final / f"model{suffix}")
    copy = tmp_path / "copy.csv"
    copy.write_text(sweep.read_text().replace(str(trained_run.run_dir), str(final)))
    table = [*head, "--conditions", "40", "--sweep"]
    last, again = (
        subprocess.run([*table, *args], capture_output=True, text=True, check=True, cwd=repo)
        for args in ([str(sweep), "--last"], [str(copy)])
    )
    cells = [out.stdout.splitlines()[-1].split(" | ")[1:5] for out in (last, again)]
    assert cells[0] == cells[1] and "final val_mae" in last.stdout
    with (trained_run.run_dir / "metrics.csv").open() as fh:
        final_mae = float(list(csv.DictReader(fh))[-1]["val_mae"])
    assert last.stdout.splitlines()[-1].endswith(f"| {final_mae:.4f} ({final_mae:.4f}) |")
    bad = subprocess.run(
        [*head, "--conditions", "0", "--sweep", str(sweep)], capture_output=True, text=True, cwd=repo
    )
    assert bad.returncode == 2 and "--conditions: '0': expected a number of conditions >= 1" in bad.stderr
