"""``model.prior='shifted'``: the shift of the observations is the shifted-mean baseline's, in the training
model, the frozen path and the predictor alike."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest
import torch

from cnmp_cli import compose_config, train
from cnmp_cli.baselines import ShiftedMeanBaseline
from cnmp_cli.batching import DemoTensors
from cnmp_cli.bench.demo_sets import SYNTHETIC, write_synthetic
from cnmp_cli.data.format import load_demos
from cnmp_cli.model.cnmp import CNMP, observed_shift
from cnmp_cli.model.spec import build_spec
from cnmp_cli.predict import Predictor
from cnmp_cli.predict.conditions import Observation
from cnmp_cli.train import TrainingInterrupted, validation_mae


def _interp(obs_t, obs_y, seen, query):
    """np.interp of each dim's observed values, with the knot (1, 0) unless a value is observed at 1."""
    B, n, D = obs_y.shape
    out = np.zeros((B, len(query[0]), D))
    for b in range(B):
        for d in range(D):
            knots = sorted((obs_t[b, i], obs_y[b, i, d]) for i in range(n) if seen[b, i, d])
            if not knots:
                continue
            if knots[-1][0] < 1.0:
                knots.append((1.0, 0.0))
            out[b, :, d] = np.interp(query[b], [k[0] for k in knots], [k[1] for k in knots])
    return out


def test_the_shift_interpolates_each_dim_s_observations_falls_to_0_at_the_end_and_has_finite_gradients():
    rng = np.random.default_rng(0)
    B, n, D, m = 6, 4, 3, 50
    obs_t = rng.random((B, n)).astype(np.float32)
    obs_t[0, 1] = 1.0  # an observation at the end holds it
    seen = rng.random((B, n, D)) < 0.6
    seen[1] = False  # a sample that observes nothing
    slot = np.ones((B, n), dtype=np.float32)
    slot[2, 3] = 0.0  # an empty slot is not observed, whatever its mask says
    obs_y = rng.normal(size=(B, n, D)).astype(np.float32)
    query = np.sort(rng.uniform(-0.1, 1.1, (B, m)), axis=1).astype(np.float32)
    y = torch.from_numpy(obs_y).requires_grad_()
    shift = observed_shift(
        torch.from_numpy(obs_t)[..., None],
        y,
        torch.from_numpy(seen.astype(np.float32)),
        torch.from_numpy(slot),
        torch.from_numpy(query)[..., None],
    )
    expected = _interp(obs_t, obs_y, seen & (slot[..., None] > 0), query)
    np.testing.assert_allclose(shift.detach().numpy(), expected, atol=1e-5)
    assert np.all(shift[1].detach().numpy() == 0.0)
    shift.sum().backward()
    assert torch.isfinite(y.grad).all() and y.grad[1].abs().sum() == 0


def test_no_observation_slots_give_no_shift():
    shift = observed_shift(
        torch.zeros(2, 0, 1),
        torch.zeros(2, 0, 3),
        torch.zeros(2, 0, 3),
        torch.zeros(2, 0),
        torch.rand(2, 5, 1),
    )
    assert shift.shape == (2, 5, 3) and not shift.any()


def test_with_parameters_but_no_gamma_trend_the_prior_is_the_mean_with_slopes_of_0(tmp_path):
    spec_set = next(s for s in SYNTHETIC if s.name == "goal-parameter")
    demos = load_demos(write_synthetic(spec_set, tmp_path / "goal.h5"))
    spec = build_spec(demos, {"prior": "mean", "param_trend": False}, "file")
    coef = spec.norm.trend_coef
    assert coef.shape[1:] == (2, 2) and not coef[:, 1].any() and not spec.norm.shape_error(2, 1)
    t = np.linspace(0, 1, 11)
    gamma = spec.norm.params(np.array([0.7]))
    np.testing.assert_allclose(spec.norm.trend(t, gamma), spec.norm.trend(t, -gamma))  # gamma plays no part


def test_an_untrained_correction_leaves_the_shifted_mean_baseline_in_the_predictor_and_the_training_model(
    tmp_path,
):
    spec_set = next(s for s in SYNTHETIC if s.name == "via-point")
    demos = load_demos(write_synthetic(spec_set, tmp_path / "via.h5"))
    spec = build_spec(demos, {"prior": "shifted", "start_at_prior": True}, "file")
    torch.manual_seed(0)
    model = CNMP(spec.config).eval()  # untrained: the network's correction of the prior starts at 0
    predictor = Predictor(model, spec)
    train = demos.split("train")
    baseline = ShiftedMeanBaseline([d.phase() for d in train], [d.sm(demos.sm_channels) for d in train])
    demo = demos.split("test")[0]
    for fractions in ([0.0], [0.0, 0.5]):
        conditions = [Observation.at(demo, demos.sm_channels, f) for f in fractions]
        mean = predictor.predict(conditions, demo.phase()).mean
        observed = [(c.t, c.values["pos"], np.ones(2)) for c in conditions]
        base = baseline.predict(observed, demo.phase())
        np.testing.assert_allclose(mean, base, atol=6e-3)  # the noisy mean demo on 101 knots, not 100
        live = predictor.condition(conditions[:1])  # a control tick's transient observation is shifted too
        if len(conditions) > 1:
            ticked = live.predict(demo.phase(), now=conditions[1]).mean
            np.testing.assert_allclose(ticked, mean, atol=1e-5)
        # PyTorch's default initialization instead: a random correction on top of the prior
        other = build_spec(demos, {"prior": "shifted"}, "file").config
        away = Predictor(CNMP(other).eval(), spec).predict(conditions, demo.phase()).mean
        assert np.abs(away - base).max() > 0.05


def test_a_network_that_starts_at_its_prior_keeps_it_where_training_does_not_beat_it_on_validation(tmp_path):
    """The prior is validated before the first step: a run whose every step is worse on validation (here
    by a learning rate far too high) keeps the untrained network, the shifted mean, as its best model, and
    trainer.patience waits on the trained steps alone; the thesis's initialization has no prior to keep."""
    file = write_synthetic(next(s for s in SYNTHETIC if s.name == "start-offsets"), tmp_path / "offsets.h5")
    demos = load_demos(file)
    spec = build_spec(demos, {"prior": "shifted", "start_at_prior": True}, "file", demos.split("train"))
    torch.manual_seed(0)
    prior = validation_mae(CNMP(spec.config), DemoTensors(demos.split("valid"), spec, "cpu"), spec)

    def overrides(start: bool, folder: str) -> list[str]:
        fast = ["trainer.steps=60", "trainer.val_every=20", "trainer.patience=2", "trainer.lr=0.3"]
        return [*fast, "trainer.lr_schedule=constant", f"model.start_at_prior={start}", f"run_dir={folder}"]

    results = {}
    for start in (True, False):
        given = overrides(start, str(tmp_path / str(start)))
        results[start] = train(*compose_config([f"data={file}", *given]), given, log=lambda message: None)
    assert results[True].best_step == 0 and results[True].best_val_mae == pytest.approx(prior, rel=1e-6)
    best = json.loads((results[True].run_dir / "model.json").read_text())["info"]
    assert best["step"] == 0 and best["val_mae"] == pytest.approx(prior, rel=1e-6)
    assert results[True].steps == 60  # patience counted from step 0 would have stopped it at 40
    # interrupted at step 50 and resumed: the prior's error comes back, and the run ends as the whole did

    def ctrl_c_at_step_50(step, steps, loss, val):
        if step == 50:
            os.kill(os.getpid(), signal.SIGINT)

    given = overrides(True, str(tmp_path / "half"))
    with pytest.raises(TrainingInterrupted) as stopped:
        train(*compose_config([f"data={file}", *given]), given, ctrl_c_at_step_50, log=lambda m: None)
    resume = [f"trainer.resume={stopped.value.run_dir}"]
    resumed = train(*compose_config(resume), resume, log=lambda message: None)
    assert (resumed.best_step, resumed.best_val_mae, resumed.steps) == (0, results[True].best_val_mae, 60)
    assert results[False].best_step > 0 and results[False].best_val_mae > 1.5 * prior
