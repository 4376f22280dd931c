"""The baselines on toy data: ProMP with the thesis's basis, GMR keeping to a mode, the DMP's start and
goal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cnmp_cli.baselines import (
    ContextualProMPBaseline,
    DMPBaseline,
    GMRBaseline,
    LinearFitBaseline,
    ProMPBaseline,
    promp_overlap,
)

T = np.linspace(0.0, 1.0, 301)  # holds t = 0.5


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


def test_the_promp_fit_is_the_packages_em_to_the_bit():
    """The E-step that inverts weight_cov once per iteration fits what the package's own E-step fits."""
    from movement_primitives.promp import ProMP

    rng = np.random.default_rng(3)
    ys = np.stack([np.c_[np.sin(3 * T + p), np.cos(2 * T) * p] for p in rng.uniform(0.5, 1.5, 4)])
    ts = np.repeat(T[None], len(ys), axis=0)
    ours = ProMPBaseline(list(ts), list(ys), n_basis=9, n_iter=20).promp
    theirs = type(ours)(2, 9)
    theirs._expectation = ProMP._expectation.__get__(theirs)  # the package's E-step
    theirs.imitate(ts, ys, n_iter=20)
    assert np.array_equal(ours.weight_mean, theirs.weight_mean) and not np.allclose(ours.weight_mean, 0)
    assert np.array_equal(ours.weight_cov, theirs.weight_cov) and ours.variance == theirs.variance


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


def _contextual_demos() -> tuple[list[np.ndarray], np.ndarray]:
    """Demos y = start + gamma sin(pi t), gamma in 1..4, starts that differ."""
    gammas = np.array([[1.0], [2.0], [3.0], [4.0], [1.5], [3.5]])
    starts = [0.0, 0.2, -0.1, 0.1, 0.05, -0.05]
    return [(s + g[0] * np.sin(np.pi * T))[:, None] for s, g in zip(starts, gammas, strict=True)], gammas


def test_the_contextual_promp_passes_through_its_start_and_moves_with_gamma():
    demos, gammas = _contextual_demos()
    model = ContextualProMPBaseline([T] * len(demos), demos, gammas)
    start = [(0.0, np.array([0.15]), np.ones(1))]
    low, _ = model.predict(start, T, np.array([1.2]))
    high, _ = model.predict(start, T, np.array([3.2]))
    assert abs(low[0, 0] - 0.15) < 0.01 and abs(high[0, 0] - 0.15) < 0.01  # through the start
    mid = len(T) // 2
    assert high[mid, 0] - low[mid, 0] == pytest.approx(2.0, abs=0.15)  # gamma's effect at t = 0.5
    plain, _ = ProMPBaseline([T] * len(demos), demos).predict(start, T)  # no gamma: one answer
    assert abs(plain[mid, 0] - low[mid, 0]) > 0.5 or abs(plain[mid, 0] - high[mid, 0]) > 0.5


def test_the_linear_fit_recovers_a_trajectory_linear_in_gamma():
    demos, gammas = _contextual_demos()
    demos = [d - d[0] for d in demos]  # starts at 0: exactly gamma sin(pi t)
    model = LinearFitBaseline([T] * len(demos), demos, gammas, grid=T)
    assert np.allclose(model.predict(np.array([2.7]), T)[:, 0], 2.7 * np.sin(np.pi * T), atol=1e-9)


def test_a_one_component_gmr_on_data_linear_in_gamma_is_the_linear_fit():
    """With one component, GMR given gamma alone is a linear regression from gamma: on demos linear in
    gamma (and noisy) its error at new gammas is the linear fit's within 5 %, on the same phase grid."""
    rng = np.random.default_rng(3)
    gammas = rng.uniform(0.0, 2.0, (12, 1))
    shape = np.stack([np.sin(np.pi * T), T**2], axis=1)  # (N, 2)
    demos = [g[0] * shape + 0.3 * T[:, None] + rng.normal(0.0, 0.02, shape.shape) for g in gammas]
    grid = 50
    gmr = GMRBaseline([T] * len(demos), demos, gammas, n_components=1, grid=grid)
    fit = LinearFitBaseline([T] * len(demos), demos, gammas, grid=np.linspace(0.0, 1.0, grid))
    errors = {"gmr": [], "fit": []}
    for g in np.linspace(0.1, 1.9, 7):
        truth = g * shape + 0.3 * T[:, None]
        errors["gmr"].append(np.abs(gmr.predict([], T, np.array([g])) - truth).mean())
        errors["fit"].append(np.abs(fit.predict(np.array([g]), T) - truth).mean())
    assert np.mean(errors["gmr"]) == pytest.approx(np.mean(errors["fit"]), rel=0.05)
    assert np.mean(errors["fit"]) < 0.02  # both near the truth, not equally far off


def test_the_dmp_of_the_conditioned_mode_avoids_where_the_dmp_of_the_mean_collides(obstacle_file):
    from cnmp_cli import load_demos
    from cnmp_cli.experiments.metrics import avoids_obstacle

    demos = load_demos(obstacle_file).split("train")
    phases, paths = [d.phase() for d in demos], [d.sm(load_demos(obstacle_file).sm_channels) for d in demos]
    goal = np.array([1.0, 0.13])  # Figure 7.2's end condition
    nearest = DMPBaseline(phases, paths).predict(None, goal, T)
    mean = DMPBaseline(phases, paths, imitate="mean").predict(None, goal, T)
    assert np.allclose(nearest[-1], goal, atol=0.02) and np.allclose(mean[-1], goal, atol=0.02)
    assert avoids_obstacle(nearest) and not avoids_obstacle(mean)
