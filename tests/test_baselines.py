"""The baselines on toy data: ProMP with the thesis's basis, GMR keeping to a mode, the DMP's start and
goal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cnmp_cli.baselines import DMPBaseline, GMRBaseline, ProMPBaseline, promp_overlap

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
