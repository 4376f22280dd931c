"""Closed-loop execution: the perturbation grammar, and CNMPs trained here driving the simulated UR10."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cnmp_cli import CnmpError, compose_config, record, train
from cnmp_cli.data.format import offsets
from cnmp_cli.execute import LoopPolicy, Perturbation, execute, parse_perturbation

from .conftest import run_cli


@pytest.mark.parametrize(
    "text, expected",
    [
        ("mass:+1.5@0.45", Perturbation("mass", [1.5], 0.45)),
        ("push:[0,40,0]@0.3:0.1", Perturbation("push", [0.0, 40.0, 0.0], 0.3, 0.1)),
        ("obstacle:[0.05,-0.1]@0.5", Perturbation("obstacle", [0.05, -0.1], 0.5)),
        ("joint:[0.1,0,0,0,0,0]@0.6", Perturbation("joint", [0.1, 0, 0, 0, 0, 0], 0.6)),
    ],
)
def test_perturbation_specs_parse_into_typed_events(text, expected):
    assert parse_perturbation(text) == expected


@pytest.mark.parametrize(
    "text, message",
    [
        ("mass+1.5@0.45", "not a perturbation"),
        ("mass:+1.5@1.5", "outside [0, 1]"),
        ("push:[0,40]@0.3:0.1", "push takes 3 finite value(s)"),
        ("push:[0,40,0]@0.3", "needs a duration"),
        ("mass:+1@0.3:0.2", "only push takes a duration"),
        ("wind:[1,2]@0.3", "not a perturbation"),
    ],
)
def test_a_bad_perturbation_spec_names_itself_and_the_grammar(text, message):
    with pytest.raises(CnmpError) as err:
        parse_perturbation(text)
    assert message in str(err.value) and text in str(err.value)


def test_a_bad_perturbation_spec_on_the_cli_exits_2_with_the_grammar(tmp_path):
    proc = run_cli("execute", str(tmp_path), "--task", "ur10-containers", "--perturb", "mass:heavy@0.5")
    assert proc.returncode == 2
    assert "mass:+KG@PHASE | push:[FX,FY,FZ]@PHASE:SECONDS" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def tiny_pick_place_data(tmp_path_factory):
    """Two pick-place demos, no validation demos."""
    root = tmp_path_factory.mktemp("pick-place")
    return record("ur10-pick-place", root / "demos.h5", n_demos=2, n_valid=0).path


def _tiny_training(data, *overrides: str):
    """A barely trained pick-place model of ``data`` (with ``overrides``): enough to drive the loop, not
    to succeed."""
    overrides = [
        "task=ur10-pick-place",
        f"task.dataset={data}",
        f"run_dir={data.parent / 'runs'}",
        "trainer.steps=100",
        "trainer.val_every=50",
        "model.hidden=32",
        "model.latent=32",
        *overrides,
    ]
    cfg, raw = compose_config(overrides)
    return train(cfg, raw, overrides).run_dir


@pytest.fixture(scope="module")
def tiny_pick_place_run(tiny_pick_place_data):
    return _tiny_training(tiny_pick_place_data)


def test_the_loop_follows_the_most_probable_expert_and_switches_only_by_the_hysteresis(
    tiny_pick_place_data, tmp_path
):
    """The loop records each tick's gate probabilities and switches expert exactly where another leads the
    followed one by more than the hysteresis. The loop conditions on every measured channel, so that the
    gate's odds move along the run; the gate's bias is then set so that expert 1 comes within a lead of
    0.025 of expert 0 at the run's closest tick: hysteresis 0.05 keeps expert 0 (the same run), 0 switches."""
    import h5py
    import torch

    from cnmp_cli.predict import Predictor

    trained = Predictor.load(_tiny_training(tiny_pick_place_data, "model.experts=2"))

    def run(h: float, predictor: Predictor):
        rollout = execute(
            None,
            "ur10-pick-place",
            params=np.array([2.0, 2.0]),
            halt=LoopPolicy(max_halt_s=0.5, expert_hysteresis=h),
            predictor=predictor,
            condition_on="all",
        )
        probs, expert = rollout.expert_probs, rollout.expert
        assert probs.shape == (rollout.outcome["ticks"], 2) and np.allclose(probs.sum(1), 1.0)
        assert expert[0] == np.argmax(probs[0])
        for i in range(1, len(expert)):
            lead = probs[i].max() - probs[i, expert[i - 1]]
            assert expert[i] == (np.argmax(probs[i]) if lead > h else expert[i - 1]), (h, i)
        return rollout

    first = run(1.0, trained)
    assert not np.diff(first.expert).any()  # a lead of 1 is never exceeded
    odds = np.log(first.expert_probs[:, 1]) - np.log(first.expert_probs[:, 0])  # (N,) expert 1 over 0
    assert first.expert[0] == 0 and odds.max() < 0
    with torch.no_grad():
        trained.model.gate.bias[1] -= float(odds.max()) - 0.05  # at most a lead of tanh(0.025) for expert 1
    shifted = Predictor(trained.model, trained.spec, trained.run_dir)
    held, free = run(0.05, shifted), run(0.0, shifted)
    assert not np.diff(held.expert).any()
    np.testing.assert_allclose(held.measured, first.measured)  # the same run, on expert 0 throughout
    assert np.diff(free.expert).any()  # without a hysteresis the loop switches where expert 1 leads
    saved = free.save(tmp_path / "rollout.h5")
    with h5py.File(saved) as f:
        np.testing.assert_array_equal(f["rollout/expert_probs"][()], free.expert_probs)


def test_the_loop_records_every_tick_and_reports_its_outcome(tiny_pick_place_run, tmp_path):
    rollout = execute(
        tiny_pick_place_run,
        "ur10-pick-place",
        params=np.array([2.0, 2.0], dtype=np.float32),
        halt=LoopPolicy(max_halt_s=0.5),
    )
    n = rollout.outcome["ticks"]
    assert n > 10 and rollout.measured.shape == (n, 9) and rollout.predicted.shape == (n, 9)
    assert rollout.expert_probs.shape == (n, 0) and not rollout.expert.any()  # one expert
    assert np.all(np.diff(rollout.phase) >= 0) and rollout.phase[0] == 0.0
    # ticks per wall-clock second: reported, not timed here (the tick's speed is cnmp bench's figure)
    assert np.isfinite(rollout.outcome["control_rate_hz"]) and rollout.outcome["control_rate_hz"] > 0
    saved = rollout.save(tmp_path / "rollout.h5")
    import h5py

    with h5py.File(saved) as f:
        assert f["rollout/measured"].shape == (n, 9)
        assert "success" in f["rollout"].attrs["outcome"]


def test_a_model_that_predicts_nan_stops_the_arm_and_keeps_the_rollout(tiny_pick_place_run, tmp_path):
    import shutil

    from safetensors.torch import load_file, save_file

    from cnmp_cli.model.checkpoint import file_sha256

    run = tmp_path / "nan-run"
    shutil.copytree(tiny_pick_place_run, run)
    weights = load_file(run / "model.safetensors")
    key = next(k for k in weights if k.endswith("query.0.bias"))
    weights[key] = weights[key] * float("nan")
    save_file(weights, run / "model.safetensors")
    meta = json.loads((run / "model.json").read_text())  # a model trained to NaN: its own weights' hash
    meta["weights_sha256"] = file_sha256(run / "model.safetensors")
    (run / "model.json").write_text(json.dumps(meta))
    out = tmp_path / "stopped.h5"
    proc = run_cli(
        "execute", str(run), "--task", "ur10-pick-place", "--params", "h_o=2,h_w=2", "--out", str(out)
    )
    assert proc.returncode == 2, proc.stderr
    assert "NaN" in proc.stderr and "the arm was stopped" in proc.stderr and "Traceback" not in proc.stderr
    assert out.exists()


def test_a_mass_perturbation_makes_the_held_object_heavier(tiny_pick_place_run):
    from cnmp_cli.tasks import get_task

    task = get_task("ur10-pick-place")
    try:
        env = task.env
        env.reset(task.episode_scene(np.random.default_rng(0), np.array([2.0, 2.0]), {}))
        obj = env.layout.obj
        before = obj.mass
        env.perturb(parse_perturbation("mass:+1.5@0.4"))
        assert obj.mass == pytest.approx(before + 1.5)
        from cnmp_cli.sim import pybullet as p

        assert p.getDynamicsInfo(obj.id, -1, physicsClientId=env.world.client)[0] == pytest.approx(
            before + 1.5
        )
    finally:
        task.close()


def _default_training(tmp_path_factory, task: str, steps: int):
    """A task's default recording and its task config's training, cut to ``steps`` (two thirds or less of
    the task's default; the assertions below hold there already), made here."""
    root = tmp_path_factory.mktemp(task)
    data = record(task, root / "demos.h5").path
    overrides = [f"task={task}", f"task.dataset={data}", f"run_dir={root / 'runs'}", f"trainer.steps={steps}"]
    cfg, raw = compose_config(overrides)
    return train(cfg, raw, overrides).run_dir


@pytest.fixture(scope="module")
def pick_place_run(tmp_path_factory):
    """The default ur10-pick-place recording (8 demos) and task config, 5000 of its 30 000 steps."""
    return _default_training(tmp_path_factory, "ur10-pick-place", steps=5000)


@pytest.mark.parametrize("params", [(2.0, 8.0), (3.0, 3.0), (7.0, 9.0)])
def test_unperturbed_pick_place_reaches_its_goal_at_a_training_a_novel_and_an_extrapolated_setting(
    pick_place_run, params
):
    """(7, 9): a taller object over a higher wall than any demo's (h_o <= 6, h_w <= 8), §7.4's first
    extrapolation setting."""
    rollout = execute(pick_place_run, "ur10-pick-place", params=np.array(params, dtype=np.float32))
    assert rollout.outcome["success"], rollout.outcome
    assert rollout.outcome["placement_error_m"] < 0.03 and not rollout.outcome["touched"]


def test_time_halts_under_a_push_and_resumes_after_it(pick_place_run):
    pushed = execute(
        pick_place_run,
        "ur10-pick-place",
        params=np.array([6.0, 4.0], dtype=np.float32),
        perturbations=[parse_perturbation("push:[0,0,-300]@0.15:0.3")],
    )
    hit = pushed.perturbations[0].applied_at_tick
    assert pushed.halted[hit : hit + 12].sum() >= 3  # pressed 300 N down, the arm falls behind: time stops
    assert not pushed.halted[hit + 30 :].any()  # and runs again once the push is over
    assert pushed.outcome["final_phase"] == 1.0 and pushed.outcome["success"], pushed.outcome


@pytest.fixture(scope="module")
def containers_run(tmp_path_factory):
    """The default ur10-containers recording (20 demos) and task config, 5000 of its 12 000 steps."""
    return _default_training(tmp_path_factory, "ur10-containers", steps=5000)


def test_a_mass_increase_during_the_carry_sends_the_box_to_the_heavy_target(containers_run):
    """§7.5: a light container gets heavier mid-carry; the estimate of the final position jumps to the
    heavy side (y < 0) and the box is placed at the heavy-category target."""
    placed = 0
    for shape, mass, spec in [
        ("cube", 0.5, "mass:+1.4@0.5"),
        ("cylinder", 0.4, "mass:+1.5@0.45"),
        ("cube", 0.6, "mass:+1.3@0.6"),
    ]:
        rollout = execute(
            containers_run,
            "ur10-containers",
            perturbations=[parse_perturbation(spec)],
            scene={"shape": shape, "mass": mass},
        )
        hit = rollout.perturbations[0].applied_at_tick
        assert hit is not None and rollout.outcome["mass"] == mass
        # before the change the estimate is not on the heavy side (heavy targets: y = -0.4); after it, while
        # the box is held (after the release the wrench no longer weighs it), it moves there
        k = [c.name for c in rollout.channels].index("gripper")
        gripper = rollout.measured[:, offsets(rollout.channels)[k]]
        release = hit + int(np.argmax(gripper[hit:] < 0.5)) if (gripper[hit:] < 0.5).any() else len(gripper)
        before, after = rollout.predicted_final[hit - 15 : hit, 1], rollout.predicted_final[hit:release, 1]
        assert np.median(before) > -0.2, (shape, spec)
        assert (after < -0.3).sum() >= 5, (shape, spec)
        placed += rollout.outcome["success"]
    assert placed >= 2


def test_a_mass_change_after_lift_off_comes_after_the_episode_s_own_lift_event(containers_run):
    pert = parse_perturbation("mass:+1.4@lift+0.05")
    assert pert.after_lift and pert.at == 0.05 and str(pert) == "mass:+1.4@lift+0.05"
    rollout = execute(
        containers_run, "ur10-containers", perturbations=[pert], scene={"shape": "cube", "mass": 0.5}
    )
    lift, applied = rollout.outcome["lift_phase"], rollout.perturbations[0].applied_at_phase
    assert lift is not None and 0.2 < lift < 0.8  # the object left the table mid-run, in the hand
    assert lift + 0.05 <= applied <= lift + 0.05 + 0.02  # at the first tick past lift-off + 0.05
    k = [c.name for c in rollout.channels].index("gripper")
    hit = rollout.perturbations[0].applied_at_tick
    assert rollout.measured[hit, offsets(rollout.channels)[k]] > 0.5  # still held when the mass came


def test_sensor_readings_are_clipped_to_the_training_range_and_low_passed():
    from types import SimpleNamespace

    from cnmp_cli import Channel
    from cnmp_cli.execute import SensorFilter

    spec = SimpleNamespace(
        sm_channels=[Channel("tcp", 1, "motor"), Channel("wrench", 2, "sensor")],
        sm_range=np.array([[0.0, -10.0, -1.0], [1.0, 10.0, 1.0]]),
    )
    filt = SensorFilter(spec, tau_s=0.1)
    first = filt({"tcp": np.array([5.0]), "wrench": np.array([3.0, 0.5])})
    assert set(first) == {"wrench"} and first["wrench"].tolist() == [3.0, 0.5]
    spike = filt({"tcp": np.array([5.0]), "wrench": np.array([700.0, 0.5])})
    assert 3.0 < spike["wrench"][0] < 10.0  # clipped to 10, then only part of the way there
    for _ in range(30):
        steady = filt({"tcp": np.array([5.0]), "wrench": np.array([700.0, 0.5])})
    assert steady["wrench"][0] == pytest.approx(10.0, abs=1e-3)
    single_spike = SensorFilter(spec, tau_s=0.0)
    for _ in range(4):
        single_spike({"tcp": np.array([0.0]), "wrench": np.array([1.0, 0.0])})
    assert single_spike({"tcp": np.array([0.0]), "wrench": np.array([9.0, 0.0])})["wrench"][0] == 1.0


def test_task_parameters_beyond_the_training_range_are_named_for_a_warning(tiny_pick_place_run):
    from cnmp_cli import Predictor

    spec = Predictor.load(tiny_pick_place_run).spec  # trained on (2, 2) and (2, 4)
    assert spec.outside_training(np.array([2.0, 3.0])) == []
    assert spec.outside_training(np.array([2.0, 4.1])) == []  # within 10 % of the span
    (far,) = spec.outside_training(np.array([2.0, 9.0]))
    assert far.startswith("h_w=9 (trained on [2, 4])")


def test_one_remembered_reading_turns_the_prediction_sooner_after_a_mass_change_than_three(containers_run):
    """§7.5's loop (``LOOP_POLICY``: one past reading): after a mass change the predicted final position
    reaches the heavy target sooner than with the policy's default three, whose remembered light readings
    outvote the heavy one for longer."""
    from cnmp_cli.experiments.containers import CONDITION_ON, LOOP_POLICY, hand_xy, near_target
    from cnmp_cli.tasks.containers import Containers

    def turn_lag(memory: int) -> float:
        rollout = execute(
            containers_run,
            "ur10-containers",
            perturbations=[parse_perturbation("mass:+1.4@lift+0.05")],
            scene={"shape": "cube", "mass": 0.5},
            halt=LoopPolicy(sensor_memory=memory),
            condition_on=CONDITION_ON,
        )
        hit = rollout.perturbations[0].applied_at_tick
        near = near_target(hand_xy(rollout)[hit:], Containers.TARGETS[("cube", "heavy")])
        assert near.any(), memory  # the prediction does reach the heavy target
        return rollout.phase[hit + int(np.argmax(near))] - rollout.phase[hit]

    assert LOOP_POLICY.sensor_memory == 1 and LoopPolicy().sensor_memory == 3
    assert turn_lag(1) < turn_lag(3)
