"""The normalization: standardization per SM dim, and the linear fit on gamma taken out per phase."""

from __future__ import annotations

import numpy as np
import pytest

from cnmp_cli.model.normalizer import Normalizer


def _demos(gammas: list[tuple[float, float]], rng: np.random.Generator):
    """Demos of unequal lengths, 2 SM dims linear in gamma at every phase: (phases, paths, params)."""
    phases, paths = [], []
    for g in gammas:
        t = np.sort(np.concatenate([[0.0, 1.0], rng.random(int(rng.integers(200, 300)))]))
        base = np.stack([np.sin(3 * t), t**2], -1)
        effect = g[0] * np.stack([np.cos(2 * t), 0 * t], -1) + g[1] * np.stack([t, np.sin(5 * t)], -1)
        phases.append(t)
        paths.append((base + effect).astype(np.float32))
    return phases, paths, np.array(gammas, dtype=np.float32)


def _fit(phases, paths, params) -> Normalizer:
    return Normalizer.fit(np.concatenate(paths), np.array([0, 2]), params).with_param_trend(
        phases, paths, params
    )


def test_the_param_trend_takes_out_the_linear_effect_of_gamma_and_adds_it_back_exactly():
    rng = np.random.default_rng(0)
    phases, paths, params = _demos([(2, 2), (2, 6), (6, 2), (6, 6), (4, 3)], rng)
    norm = _fit(phases, paths, params)
    grid = np.linspace(0, 1, 57)
    left_over = []
    for t, y, g in zip(phases, paths, params, strict=True):
        gamma = norm.params(g)
        net = norm.sm(y, t, gamma)
        back, _ = norm.sm_back(net, np.ones_like(net), t, gamma)
        np.testing.assert_allclose(back, y, atol=1e-5)
        left_over.append(np.stack([np.interp(grid, t, net[:, i]) for i in range(2)], -1))
    # paths linear in gamma leave nothing over, up to the knots' linear interpolation
    assert np.abs(np.array(left_over)).max() < 0.01
    # and a gamma outside the demos' range is mapped with the same intercept and slope
    t = np.linspace(0, 1, 11)
    expected = np.stack([np.sin(3 * t), t**2], -1)
    expected += np.stack([np.cos(2 * t), 0 * t], -1) * 9 + np.stack([t, np.sin(5 * t)], -1) * 11
    np.testing.assert_allclose(
        norm.trend(t, norm.params(np.array([9.0, 11.0]))) + norm.sm_mean, expected, atol=0.02
    )


def test_a_normalization_with_a_trend_needs_the_phase_and_gamma_and_survives_its_json():
    rng = np.random.default_rng(1)
    phases, paths, params = _demos([(1, 1), (3, 1), (1, 3)], rng)
    norm = _fit(phases, paths, params)
    with pytest.raises(ValueError, match="phase and gamma"):
        norm.sm(paths[0])
    again = Normalizer.from_json(norm.to_json())
    np.testing.assert_array_equal(again.trend_coef, norm.trend_coef)
    plain = Normalizer.fit(np.concatenate(paths), np.array([0, 2]), params)
    assert "trend_coef" not in plain.to_json() and Normalizer.from_json(plain.to_json()).trend_coef is None
    assert plain.trend(np.linspace(0, 1, 5), norm.params(params[0])) == 0.0


def test_one_phase_and_many_give_the_same_trend_clamped_to_the_end_knots_and_a_new_slope_is_used():
    rng = np.random.default_rng(2)
    phases, paths, params = _demos([(1, 1), (3, 1), (1, 3), (2, 2)], rng)
    norm = _fit(phases, paths, params)
    gamma = norm.params(np.array([5.0, -1.0]))
    t = np.array([-0.3, 0.0, 0.123, 0.5, 0.999, 1.0, 1.4])
    many = norm.trend(t, gamma)
    np.testing.assert_allclose([norm.trend(float(x), gamma) for x in t], many, atol=1e-6)
    np.testing.assert_array_equal(many[0], many[1])  # before 0: the first knot's value
    np.testing.assert_array_equal(many[-1], many[-2])  # after 1: the last knot's
    norm.trend_coef = 2 * norm.trend_coef  # the table kept for this gamma is not reused
    np.testing.assert_allclose(norm.trend(t, gamma), 2 * many, rtol=1e-5, atol=1e-6)


def test_without_parameters_the_mean_prior_is_the_mean_demo_at_each_phase_and_needs_no_gamma():
    rng = np.random.default_rng(3)
    phases, paths, params = _demos([(1, 1), (3, 1), (1, 3), (2, 2)], rng)
    norm = Normalizer.fit(np.concatenate(paths), np.array([0, 2]), None).with_param_trend(phases, paths, None)
    assert norm.trend_coef.shape[1] == 1 and not norm.shape_error(2, 0)
    t = np.linspace(0, 1, 23)
    mean_demo = np.mean(
        [
            np.stack([np.interp(t, p, y[:, i]) for i in range(2)], -1)
            for p, y in zip(phases, paths, strict=True)
        ],
        0,
    )
    zero = np.zeros((len(t), 2), dtype=np.float32)
    back, _ = norm.sm_back(zero, zero, t)  # the network's 0 is the mean demo
    np.testing.assert_allclose(back, mean_demo, atol=0.01)
    np.testing.assert_allclose(norm.sm(mean_demo, t), zero, atol=0.01 / norm.sm_std.min())
    again = Normalizer.from_json(norm.to_json())
    np.testing.assert_allclose(again.sm_back(zero, zero, t)[0], back)
