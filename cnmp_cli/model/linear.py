"""Per-phase linear regression of demonstrations on their task parameters, shared by the normalizer's gamma
trend and the linear-fit baseline. Shapes: J demos, N_j samples each, D dims, P parameters, G grid phases."""

from __future__ import annotations

import numpy as np


def resample(phase: np.ndarray, y: np.ndarray, query: np.ndarray) -> np.ndarray:
    """``y`` (N, D) at ``phase`` (N,) linearly interpolated at ``query`` (m,): (m, D)."""
    return np.stack([np.interp(query, phase, y[:, d]) for d in range(y.shape[1])], axis=1)


def fit_on_params(phases: list[np.ndarray], paths: list[np.ndarray], params: np.ndarray, grid: np.ndarray):
    """At each phase of ``grid`` (G,), the least-squares fit of the demos' values (``paths`` (N_j, D) at
    ``phases`` (N_j,)) on [1, gamma] with ``params`` (J, P); the minimum-norm one where J <= P.
    Returns the coefficients (1 + P, G, D): row 0 the intercept, rows 1.. the slopes."""
    ys = np.stack([resample(p, y, grid) for p, y in zip(phases, paths, strict=True)])  # (J, G, D)
    design = np.hstack([np.ones((len(ys), 1)), np.asarray(params, dtype=float).reshape(len(ys), -1)])
    coef = np.linalg.lstsq(design, ys.reshape(len(ys), -1), rcond=None)[0]
    return coef.reshape(design.shape[1], *ys.shape[1:])
