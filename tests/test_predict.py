"""Prediction: conditioning passes through its conditions, the thesis's conditions pick one mode,
condition parsing, output files, checkpoint safety and ensembles of runs."""

from __future__ import annotations

import csv
import json
import re

import h5py
import numpy as np
import pytest

from cnmp_cli import CnmpError, Observation, Predictor, load_demos
from cnmp_cli.config import compose_config
from cnmp_cli.predict import (
    Ensemble,
    held_out_errors,
    load_predictor,
    parse_condition,
    parse_params,
    read_conditions,
)
from cnmp_cli.record import record
from cnmp_cli.run import Run
from cnmp_cli.tasks.synthetic import Obstacle2D
from cnmp_cli.train import train

from .conftest import run_cli


@pytest.fixture(scope="module")
def predictor(trained_run):
    return Predictor.load(trained_run.run_dir)


def test_prediction_conditioned_at_a_demo_start_passes_through_it(predictor, obstacle_file):
    for demo in load_demos(obstacle_file).demos:
        start = {name: demo.obs[name][0] for name in ("x", "y")}
        pred = predictor.predict([Observation(0.0, start)], 100)
        y_mean, y_std = pred.channel("y")
        assert abs(y_mean[0, 0] - start["y"][0]) < 0.04, demo.name  # y spans 0.9
        assert y_std[0, 0] < 0.05
        truth = np.interp(pred.t, demo.phase(), demo.obs["y"][:, 0])
        assert np.mean(np.abs(y_mean[:, 0] - truth)) < 0.025, demo.name  # model.time_init=0: up to 0.033


@pytest.mark.parametrize("cond, side", [("t=0.2,x=0.2,y=-0.37", -1), ("t=1,x=1,y=0.13", 1)])
def test_thesis_conditions_give_a_mean_that_avoids_the_obstacle_on_one_side(predictor, cond, side):
    obs = parse_condition(cond, predictor.channels)
    pred = predictor.predict([obs], 200)
    xy = np.column_stack([pred.channel("x")[0], pred.channel("y")[0]])
    assert Obstacle2D.clearance(xy) > 0
    assert np.sign(np.interp(0.5, pred.t, xy[:, 1])) == side


def test_conditions_parse_scalars_and_lists_and_refuse_what_is_not_valid(predictor):
    obs = parse_condition("t=0.5, y=[0.25]", predictor.channels)
    assert obs.t == 0.5 and obs.values["y"].tolist() == [0.25] and "x" not in obs.values
    for bad, message in [
        ("t=1.5,x=0", "outside [0, 1]"),
        ("x=0", "exactly one t"),
        ("t=0,z=1", "unknown channel 'z'"),
        ("t=0,x=[1,2]", "x has 2 values, expected 1"),
        ("t=0,x=abc", "not a number"),
        ("t=0,x=nan", "finite"),
        ("t=0", "names no channel"),
    ]:
        with pytest.raises(CnmpError, match=message.replace("[", r"\[").replace("]", r"\]")):
            parse_condition(bad, predictor.channels)


def test_params_need_every_param_channel():
    from cnmp_cli import Channel

    chans = [Channel("h_o", 1, "param"), Channel("h_w", 1, "param")]
    assert parse_params("h_o=3,h_w=4", chans).tolist() == [3.0, 4.0]
    with pytest.raises(CnmpError, match="missing h_w"):
        parse_params("h_o=3", chans)


def test_condition_file_rows_become_conditions(predictor, tmp_path):
    path = tmp_path / "conds.csv"
    path.write_text("t,x,y\n0,0,-0.2\n1,,0.1\n")
    conds = read_conditions(path, predictor.channels)
    assert [(c.t, sorted(c.values)) for c in conds] == [(0.0, ["x", "y"]), (1.0, ["y"])]
    path.write_text("t,x,q\n0,0,1\n")
    with pytest.raises(CnmpError, match="unknown column 'q'"):
        read_conditions(path, predictor.channels)
    from cnmp_cli import Channel

    path.write_text("t,pos_0,pso_1\n0,0.1,0.2\n")  # a typo in a column of a 2-d channel: the typo is named
    with pytest.raises(CnmpError, match=r"unknown column 'pso_1', expected t and pos_0, pos_1"):
        read_conditions(path, [Channel("pos", 2, "motor")])


@pytest.mark.parametrize("suffix", [".csv", ".h5", ".npz"])
def test_predictions_are_written_by_suffix_and_read_back(predictor, tmp_path, suffix):
    pred = predictor.predict([Observation(0.0, {"y": np.array([0.1])})], 50)
    path = pred.save(tmp_path / f"pred{suffix}")
    if suffix == ".csv":
        table = np.loadtxt(path, delimiter=",", skiprows=1)
        mean = table[:, 1:3]
        assert path.read_text().splitlines()[0] == "t,x_mean,y_mean,x_std,y_std"
    elif suffix == ".h5":
        with h5py.File(path) as f:
            mean = f["mean"][()]
            assert [c["name"] for c in json.loads(f.attrs["channels"])] == ["x", "y"]
    else:
        mean = np.load(path)["mean"]
    np.testing.assert_allclose(mean, pred.mean, rtol=1e-6)
    with pytest.raises(CnmpError, match="unknown suffix"):
        pred.save(tmp_path / "pred.txt")


def test_a_checkpoint_is_never_unpickled(trained_run, tmp_path):
    import pickle
    import shutil

    run = tmp_path / "run"
    shutil.copytree(trained_run.run_dir, run)
    (run / "model.safetensors").write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    with pytest.raises(CnmpError, match="does not match the SHA-256 in model.json"):
        Predictor.load(run)
    meta = json.loads((run / "model.json").read_text())
    del meta["weights_sha256"]
    (run / "model.json").write_text(json.dumps(meta | {"version": 1}))  # as written before the hash
    with pytest.raises(CnmpError, match="not a readable safetensors file"):
        Predictor.load(run)


@pytest.mark.parametrize("offset", [0.1, 0.5, 0.999])
def test_a_checkpoint_with_one_flipped_byte_is_refused_and_one_written_before_the_hash_still_loads(
    trained_run, tmp_path, offset
):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(trained_run.run_dir, run)
    start = [Observation(0.0, {"y": np.array([0.1])})]
    expected = Predictor.load(run).predict(start, 20).mean
    weights = bytearray((run / "model.safetensors").read_bytes())
    at = int(offset * (len(weights) - 1))
    weights[at] ^= 0x01
    (run / "model.safetensors").write_bytes(bytes(weights))
    with pytest.raises(CnmpError, match="does not match the SHA-256"):
        Predictor.load(run)
    weights[at] ^= 0x01
    (run / "model.safetensors").write_bytes(bytes(weights))
    meta = json.loads((run / "model.json").read_text())
    del meta["weights_sha256"]
    (run / "model.json").write_text(json.dumps(meta | {"version": 1}))
    np.testing.assert_array_equal(Predictor.load(run).predict(start, 20).mean, expected)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("sm_std", [1.0], "normalization.sm_std has shape (1,), expected (2,)"),
        (
            "trend_coef",
            [[[0.0, 0.0]]],
            "normalization.trend_coef has shape (1, 1, 2), expected (knots >= 2, 1, 2)",
        ),
        ("trend_coef", [[0.0], [0.0, 1.0]], "not a cnmp model description"),
        ("param_slope", [[[0.0, 0.0]], [[0.0, 0.0]]], "not a cnmp model description"),
    ],
)
def test_a_model_json_whose_normalization_does_not_fit_the_model_is_one_clear_error(
    trained_run, tmp_path, key, value, message
):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(trained_run.run_dir, run)
    meta = json.loads((run / "model.json").read_text())
    meta["normalization"][key] = value
    (run / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CnmpError, match=re.escape(message)):
        Predictor.load(run)


def test_a_folder_without_a_model_is_refused(tmp_path):
    with pytest.raises(CnmpError, match="no trained model here"):
        Predictor.load(tmp_path)


def _short_run(task: str, data, root, seed: int):
    overrides = [f"task={task}", f"task.dataset={data}", f"run_dir={root}", "trainer.steps=300"]
    overrides += [f"trainer.seed={seed}", "trainer.val_every=100"]
    cfg, raw = compose_config(overrides)
    return train(cfg, raw, overrides).run_dir


def test_an_ensemble_predicts_the_moment_matched_mixture_of_its_members(trained_run, obstacle_file, tmp_path):
    other = _short_run("obstacle2d", obstacle_file, tmp_path / "runs", seed=1)
    a, b = Predictor.load(trained_run.run_dir), Predictor.load(other)
    both = load_predictor(trained_run.run_dir, [other])
    assert isinstance(both, Ensemble) and both.spec.sm_channels == a.spec.sm_channels
    start = [Observation(0.0, {"x": np.array([0.0]), "y": np.array([0.1])})]
    pa, pb, pe = (p.predict(start, 50) for p in (a, b, both))
    assert np.abs(pa.mean - pb.mean).max() > 0.01  # two different models
    assert np.allclose(pe.mean, (pa.mean + pb.mean) / 2, atol=1e-6)
    var = (pa.std**2 + pa.mean**2 + pb.std**2 + pb.mean**2) / 2 - pe.mean**2
    assert np.allclose(pe.std, np.sqrt(var), atol=1e-6)
    assert np.all(pe.std >= np.minimum(pa.std, pb.std) - 1e-9)  # the spread of the means only adds
    twice = Ensemble([a, a]).predict(start, 50)
    assert np.allclose(twice.mean, pa.mean, atol=1e-6) and np.allclose(twice.std, pa.std, atol=1e-5)
    live = both.condition(start)  # what the control loop does: add an observation, then take it away
    handle = live.add(Observation(0.5, {"y": np.array([0.4])}))
    assert np.abs(live.predict(50).mean - pe.mean).max() > 0.01
    live.remove(handle)
    assert np.allclose(live.predict(50).mean, pe.mean, atol=1e-6)


def test_an_ensemble_of_runs_on_other_channels_is_refused(trained_run, tmp_path):
    blend = record("tanh-blend", tmp_path / "blend.h5").path
    other = _short_run("tanh-blend", blend, tmp_path / "runs", seed=0)
    with pytest.raises(CnmpError, match="an ensemble member has other channels"):
        load_predictor(trained_run.run_dir, [other])


def test_predict_split_reports_each_demo_s_error_as_training_measured_it(trained_run, tmp_path):
    out = tmp_path / "errors.csv"
    done = run_cli("predict", str(trained_run.run_dir), "--split", "valid", "--out", str(out))
    assert done.returncode == 0, done.stderr
    with out.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    valid = load_demos(Run(trained_run.run_dir).dataset).masks["valid"]
    assert [r["demo"] for r in rows] == valid and list(rows[0]) == ["demo", "x_mae", "y_mae", "all_mae"]
    for r in rows:  # all SM dims: here x and y, one dim each
        assert float(r["all_mae"]) == pytest.approx((float(r["x_mae"]) + float(r["y_mae"])) / 2)
    # equal-length demos: the mean over them is the val_mae that picked the best checkpoint
    mean = float(np.mean([float(r["all_mae"]) for r in rows]))
    assert mean == pytest.approx(trained_run.best_val_mae, rel=1e-3)
    assert f"mean of {len(valid)}" in done.stdout
    demos = load_demos(Run(trained_run.run_dir).dataset).split("valid")
    both_ends = held_out_errors(Predictor.load(trained_run.run_dir), demos, [0.0, 1.0])
    assert np.mean([e.overall for e in both_ends]) != pytest.approx(mean, rel=1e-3)  # the fractions count
    again = run_cli("predict", str(trained_run.run_dir), "--split", "valid", "--condition-at", "0,1")
    assert again.returncode == 0, again.stderr
    overall = np.mean([e.overall for e in both_ends])
    assert "conditioned at 0, 1" in again.stdout and f"{overall:.4g}" in again.stdout


def test_predict_split_with_members_reports_the_ensemble_s_error(trained_run):
    run = str(trained_run.run_dir)
    alone = run_cli("predict", run, "--split", "valid")
    twice = run_cli("predict", run, "--member", run, "--split", "valid")  # an ensemble of one run twice
    assert alone.returncode == 0 and twice.returncode == 0, twice.stderr
    demos = load_demos(Run(run).dataset).split("valid")
    ensemble = held_out_errors(load_predictor(run, [run]), demos)
    single = held_out_errors(Predictor.load(run), demos)
    assert [e.overall for e in ensemble] == pytest.approx([e.overall for e in single], rel=1e-5)
    assert f"{np.mean([e.overall for e in ensemble]):.4g}" in twice.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--split", "test"], "--split test: .* has no such split, expected one of: train, valid"),
        (
            ["--split", "valid", "--cond", "t=0,x=0,y=0"],
            "--split valid: conditions each demo itself, expected no --cond",
        ),
        (
            ["--split", "valid", "--condition-at", "0,2"],
            r"--condition-at 0,2: expected fractions in \[0, 1\]",
        ),
        (["--condition-at", "0"], "--condition-at: only with --split"),
        (
            ["--split", "valid", "--sigma-lw", "0.1"],
            "--split valid: conditions each demo itself, expected no --sigma-lw",
        ),
    ],
)
def test_predict_split_misuse_is_one_line_exit_2(trained_run, args, message):
    done = run_cli("predict", str(trained_run.run_dir), *args)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1 and re.search(message, lines[0]), done.stderr
