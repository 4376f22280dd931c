"""The movement-primitive baselines that ``cnmp reproduce`` puts next to the CNMP: ProMP, DMP and GMR.

All three work on phase t in [0, 1] and trajectories (N, D) in the data's units, and are conditioned on
the same observations as the CNMP: ``(t, values (D,), mask (D,))``, mask 1 where a value is observed.

- **ProMP** (``movement_primitives.promp.ProMP``, ``imitate`` and ``condition_position``) as the thesis's
  baseline: 31 Gaussian basis functions of width sigma = 0.05 on t in [0, 1]. The package sets the width
  through an overlap: h = sigma^2 = -1 / (8 n^2 ln overlap), so sigma = 0.05 with n = 31 is
  overlap = exp(-1 / (8 n^2 sigma^2)) = 0.9493 (its default 0.7 would be sigma = 0.019).
- **DMP** (``movement_primitives.dmp.DMP``): imitates the mean demonstration and is conditioned on a start
  and a goal only (the point-attractor form admits nothing else).
- **GMR** (``gmr.GMM``): a Gaussian mixture over whole demonstrations, each sampled at ``grid`` phases
  (and, with task parameters, their values in front), fitted by EM (scikit-learn); conditioning on
  observed points (at the nearest grid phase) and parameters is Gaussian mixture regression, which keeps
  the modes apart where one Gaussian (ProMP) averages them.
"""

from __future__ import annotations

import math

import numpy as np

Condition = tuple[float, np.ndarray, np.ndarray]  # (t, values (D,), mask (D,))

PROMP_BASIS = 31
PROMP_SIGMA = 0.05
UNOBSERVED_VAR = 1e6  # the variance given to a dimension a condition does not observe
OBSERVED_VAR = 1e-6  # a condition's own variance (the thesis conditions on exact points)


def promp_overlap(n_basis: int = PROMP_BASIS, sigma: float = PROMP_SIGMA) -> float:
    """The movement-primitives ``overlap`` that makes its basis width h equal sigma^2."""
    return math.exp(-1.0 / (8.0 * n_basis**2 * sigma**2))


def _promp_class():
    from movement_primitives.promp import ProMP

    class ThesisProMP(ProMP):
        """movement-primitives' ProMP with basis width sigma (the package fixes overlap 0.7 by default)."""

        overlap = promp_overlap()

        def _rbfs_1d_point(self, t, t_max=1.0, overlap=None):
            return super()._rbfs_1d_point(t, t_max, self.overlap)

        def _rbfs_nd_sequence(self, T, overlap=None):
            return super()._rbfs_nd_sequence(np.array(T, dtype=float), self.overlap)

        def _rbfs_1d_sequence(self, T, overlap=None, normalize=True):
            return super()._rbfs_1d_sequence(np.array(T, dtype=float), self.overlap, normalize)

        def condition_position(self, y_mean, y_cov=None, t=0, t_max=1.0):
            plain = super().condition_position(y_mean, y_cov, t, t_max)
            out = ThesisProMP(self.n_dims, self.n_weights_per_dim)
            out.from_weight_distribution(plain.weight_mean, plain.weight_cov)
            return out

    return ThesisProMP


class ProMPBaseline:
    """A ProMP fitted to demos (list of (N_i, D) on phases (N_i,)) with ``imitate`` (EM, ``n_iter`` steps at
    most; each costs two (D n_basis)^2 pseudo-inverses per demo)."""

    name = "ProMP"

    def __init__(
        self,
        phases: list[np.ndarray],
        trajectories: list[np.ndarray],
        n_basis: int = PROMP_BASIS,
        n_iter: int = 100,
    ):
        dims = trajectories[0].shape[1]
        self.promp = _promp_class()(dims, n_basis)
        # imitate wants equally long demos: resample each onto the first demo's phases
        grid = np.asarray(phases[0], dtype=float)
        ys = np.stack([resample(p, y, grid) for p, y in zip(phases, trajectories, strict=True)])
        self.promp.imitate(np.repeat(grid[None], len(ys), axis=0), ys, n_iter=n_iter)

    def predict(self, conditions: list[Condition], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Condition on each point in turn; mean and std (m, D) at phases ``t`` (m,)."""
        promp = self.promp
        for tc, values, mask in conditions:
            var = np.where(np.asarray(mask) > 0, OBSERVED_VAR, UNOBSERVED_VAR)
            promp = promp.condition_position(np.where(mask > 0, values, 0.0), np.diag(var), t=float(tc))
        t = np.asarray(t, dtype=float)
        return promp.mean_trajectory(t.copy()), np.sqrt(np.maximum(promp.var_trajectory(t.copy()), 0.0))


class DMPBaseline:
    """A DMP imitating the mean of the demos; conditioned by its start and goal."""

    name = "DMP"

    def __init__(
        self, phases: list[np.ndarray], trajectories: list[np.ndarray], n_weights: int = PROMP_BASIS
    ):
        from movement_primitives.dmp import DMP

        grid = np.asarray(phases[0], dtype=float)
        mean = np.mean([resample(p, y, grid) for p, y in zip(phases, trajectories, strict=True)], axis=0)
        dt = float(grid[1] - grid[0])
        self.dmp = DMP(mean.shape[1], execution_time=1.0, dt=dt, n_weights_per_dim=n_weights)
        self.dmp.imitate(grid, mean)
        self.mean_start, self.mean_goal = mean[0], mean[-1]

    def predict(self, start: np.ndarray | None, goal: np.ndarray | None, t: np.ndarray) -> np.ndarray:
        """The rollout (m, D) at phases ``t`` from ``start`` to ``goal`` (None: the mean demo's)."""
        start = self.mean_start if start is None else np.asarray(start, dtype=float)
        goal = self.mean_goal if goal is None else np.asarray(goal, dtype=float)
        self.dmp.configure(start_y=start, goal_y=goal)
        times, y = self.dmp.open_loop(step_function="euler")
        return resample(times / times[-1], y, np.asarray(t, dtype=float))


class GMRBaseline:
    """A Gaussian mixture over whole demos (and their task parameters), conditioned by GMR."""

    name = "GMR"

    def __init__(
        self,
        phases: list[np.ndarray],
        trajectories: list[np.ndarray],
        params: np.ndarray | None = None,
        n_components: int = 2,
        grid: int = 25,
        seed: int = 0,
    ):
        from gmr import GMM
        from sklearn.mixture import GaussianMixture

        self.grid = np.linspace(0.0, 1.0, grid)
        self.dims = trajectories[0].shape[1]
        self.n_params = 0 if params is None else np.asarray(params).shape[1]
        rows = np.stack(
            [resample(p, y, self.grid).ravel() for p, y in zip(phases, trajectories, strict=True)]
        )
        if self.n_params:
            rows = np.hstack([np.asarray(params, dtype=float), rows])
        self.scale = rows.std(axis=0) + 1e-6
        self.offset = rows.mean(axis=0)
        z = (rows - self.offset) / self.scale
        k = min(n_components, len(rows))
        mix = GaussianMixture(k, covariance_type="full", reg_covar=1e-3, random_state=seed, n_init=3).fit(z)
        self.gmm = GMM(k, mix.weights_, mix.means_, mix.covariances_, random_state=seed)

    def predict(
        self, conditions: list[Condition], t: np.ndarray, params: np.ndarray | None = None
    ) -> np.ndarray:
        """The conditional mean (m, D) at phases ``t`` given points (at the nearest grid phase), params."""
        index, value = [], []
        if self.n_params and params is not None:
            index += list(range(self.n_params))
            value += list(np.asarray(params, dtype=float))
        for tc, values, mask in conditions:
            k = int(np.argmin(np.abs(self.grid - tc)))
            for d in np.flatnonzero(np.asarray(mask) > 0):
                i = self.n_params + k * self.dims + int(d)
                if i not in index:
                    index.append(i)
                    value.append(float(values[d]))
        index = np.array(index, dtype=int)
        z = (np.array(value) - self.offset[index]) / self.scale[index]
        rest = np.setdiff1d(np.arange(len(self.offset)), index)
        mean = self.offset.copy()
        mean[index] = value
        if len(index):
            mean[rest] = self.gmm.predict(index, z[None])[0] * self.scale[rest] + self.offset[rest]
        traj = mean[self.n_params :].reshape(len(self.grid), self.dims)
        return resample(self.grid, traj, np.asarray(t, dtype=float))


def resample(phase: np.ndarray, y: np.ndarray, query: np.ndarray) -> np.ndarray:
    """``y`` (N, D) at ``phase`` (N,) linearly interpolated at ``query`` (m,): (m, D)."""
    return np.stack([np.interp(query, phase, y[:, d]) for d in range(y.shape[1])], axis=1)
