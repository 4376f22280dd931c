"""Experts on the multimodal ``modes`` task: from one observation where it names the mode, K = 4 experts
follow that mode's demo where a one-Gaussian CNMP of the same size and budget does not; the prediction
carries every expert's mode and probability, in the CLI's table and files."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from cnmp_cli import compose_config, load_demos, record, train
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.tasks.synthetic import Modes

from .conftest import run_cli

SMALL = ["model.hidden=64", "model.latent=64", "trainer.steps=4000", "trainer.val_every=500"]


@pytest.fixture(scope="module")
def modes(tmp_path_factory):
    """The modes file (24 training, 8 validation, 24 test demos) and a K = 1 and a K = 4 run on it."""
    folder = tmp_path_factory.mktemp("modes")
    path = record("modes", folder / "modes.h5", n_test=24, seed=0).path
    runs = {}
    for k in (1, 4):
        overrides = ["task=modes", f"task.dataset={path}", f"run_dir={folder / 'runs'}", f"model.experts={k}"]
        cfg, raw = compose_config([*overrides, *SMALL])
        runs[k] = train(cfg, raw, log=lambda message: None).run_dir
    return path, runs


def _recovered(run, demos) -> tuple[np.ndarray, np.ndarray]:
    """Per demo: whether the chosen expert's mean is within 0.05 of it (mean absolute error), conditioned on
    one sample where the modes lie at least 0.25 apart; and its mode."""
    predictor, rng = Predictor.load(run), np.random.default_rng(5)
    hits = []
    for demo in demos:
        phase = demo.phase()
        i = int(rng.choice(np.flatnonzero(Modes.separation(phase) >= 0.25)))
        prediction = predictor.predict([Observation(float(phase[i]), {"y": demo.obs["y"][i]})], phase)
        hits.append(np.abs(prediction.mean[:, 0] - demo.obs["y"][:, 0]).mean() < 0.05)
    return np.array(hits), np.array([d.scene["mode"] for d in demos])


def test_four_experts_recover_each_mode_from_one_observation_where_one_gaussian_does_not(modes):
    path, runs = modes
    test = load_demos(path).split("test")
    experts, mode = _recovered(runs[4], test)
    single, _ = _recovered(runs[1], test)
    assert experts.mean() >= 0.75 and single.mean() <= experts.mean() - 0.4
    assert all(experts[mode == k].mean() >= 0.5 for k in range(Modes.MODES))


def test_predict_prints_the_modes_and_writes_each_experts_columns(modes, tmp_path):
    _, runs = modes
    out = tmp_path / "p.csv"
    proc = run_cli(
        "predict", str(runs[4]), "--cond", "t=0.4,y=0.5", "--out", str(out), "--plot", str(tmp_path / "p.png")
    )
    assert proc.returncode == 0, proc.stderr
    assert "modes: expert 0 p=" in proc.stdout and "(the most probable)" in proc.stdout
    header = next(csv.reader(out.open()))
    assert header[:3] == ["t", "y_mean", "y_std"] and {"y_mean_e3", "y_std_e3", "p_e3"} <= set(header)
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    probs = rows[0, [header.index(f"p_e{k}") for k in range(4)]]
    chosen = int(np.argmax(probs))
    assert np.isclose(probs.sum(), 1.0) and np.allclose(
        rows[:, 1], rows[:, header.index(f"y_mean_e{chosen}")]
    )
