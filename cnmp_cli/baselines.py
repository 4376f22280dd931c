"""The baselines that ``cnmp reproduce`` puts next to the CNMP: ProMP, DMP, GMR, contextual ProMP and a
linear fit.

All work on phase t in [0, 1] and trajectories (N, D) in the data's units, and are conditioned on
the same observations as the CNMP: ``(t, values (D,), mask (D,))``, mask 1 where a value is observed.

- **ProMP** (``movement_primitives.promp.ProMP``, ``imitate`` and ``condition_position``) as the thesis's
  baseline: 31 Gaussian basis functions of width sigma = 0.05 on t in [0, 1]. The package sets the width
  through an overlap: h = sigma^2 = -1 / (8 n^2 ln overlap), so sigma = 0.05 with n = 31 is
  overlap = exp(-1 / (8 n^2 sigma^2)) = 0.9493 (its default 0.7 would be sigma = 0.019).
- **DMP** (``movement_primitives.dmp.DMP``): conditioned on a start and a goal only (the point-attractor
  form admits nothing else), it imitates the demo nearest them (the conditioned mode), not their mean.
- **Contextual ProMP**: a Gaussian over [gamma, ProMP weights] of the demos, conditioned on gamma and
  then on observed points, for tasks with parameters gamma.
- **Linear fit**: the simplest model that uses gamma, a per-phase least-squares fit on [1, gamma].
- **Shifted mean**: the mean demo, moved at each observed point by that point's offset from it, offsets
  linear in phase between the points (constant before the first) and back to 0 at the end unless the end
  is observed: what a user writes in five lines to put a demo at a new start.
- **GMR** (``gmr.GMM``): a Gaussian mixture over whole demonstrations, each sampled at ``grid`` phases
  (and, with task parameters, their values in front), fitted by EM (scikit-learn); conditioning on
  observed points (at the nearest grid phase) and parameters is Gaussian mixture regression, which keeps
  the modes apart where one Gaussian (ProMP) averages them.
"""

from __future__ import annotations

import math

import numpy as np

from cnmp_cli.model.linear import fit_on_params, resample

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

        _inverted = None  # (weight_cov, its pseudo-inverse): the E-step's, once per EM iteration

        def _expectation(self, PhiHTR, PhiHTHPhiT):
            """The package's E-step with pinv(weight_cov) computed once per EM iteration (its M-step assigns a
            new weight_cov), where the package computes it twice per demo: n + 1 pseudo-inverses an
            iteration for n demos, not 3n. The same computation: bit-equal in the test (one BLAS thread);
            a multi-threaded BLAS may round differently in the last digits."""
            if self._inverted is None or self._inverted[0] is not self.weight_cov:
                self._inverted = (self.weight_cov, np.linalg.pinv(self.weight_cov))
            inverse = self._inverted[1]
            cov = np.linalg.pinv(PhiHTHPhiT / self.variance + inverse)
            return cov.dot(PhiHTR / self.variance + inverse.dot(self.weight_mean)), cov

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
    most; each costs n + 1 pseudo-inverses of (D n_basis)^2 for n demos)."""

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
        return _conditioned(self.promp, conditions, t)


def _conditioned(promp, conditions: list[Condition], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``promp`` conditioned on each point in turn: mean and std (m, D) at phases ``t`` (m,)."""
    for tc, values, mask in conditions:
        var = np.where(np.asarray(mask) > 0, OBSERVED_VAR, UNOBSERVED_VAR)
        promp = promp.condition_position(np.where(mask > 0, values, 0.0), np.diag(var), t=float(tc))
    t = np.asarray(t, dtype=float)
    return promp.mean_trajectory(t.copy()), np.sqrt(np.maximum(promp.var_trajectory(t.copy()), 0.0))


class ContextualProMPBaseline:
    """A ProMP whose weights depend on the task parameters gamma: a Gaussian over [gamma, weights] of the
    demos (each demo's weights by least squares onto the basis), conditioned on gamma, then on observed
    points as ``ProMPBaseline``. ``phases`` / ``trajectories`` as for ``ProMPBaseline``, ``params`` (n, P)."""

    name = "contextual ProMP"

    def __init__(
        self,
        phases: list[np.ndarray],
        trajectories: list[np.ndarray],
        params: np.ndarray,
        n_basis: int = PROMP_BASIS,
        jitter: float = 1e-8,
    ):
        self.dims, self.n_basis = trajectories[0].shape[1], n_basis
        basis = _promp_class()(self.dims, n_basis)
        grid = np.asarray(phases[0], dtype=float)
        weights = np.stack(
            [basis.weights(grid, resample(p, y, grid)) for p, y in zip(phases, trajectories, strict=True)]
        )  # (n, D * n_basis)
        params = np.asarray(params, dtype=float).reshape(len(weights), -1)
        joint = np.hstack([params, weights])
        self.n_params = params.shape[1]
        self.mean = joint.mean(axis=0)
        self.cov = np.cov(joint, rowvar=False) + jitter * np.eye(joint.shape[1])

    def predict(
        self, conditions: list[Condition], t: np.ndarray, params: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std (m, D) at phases ``t`` (m,) given gamma ``params`` (P,) and then ``conditions``."""
        P = self.n_params
        gain = self.cov[P:, :P] @ np.linalg.pinv(self.cov[:P, :P])  # (W, P)
        mean = self.mean[P:] + gain @ (np.asarray(params, dtype=float) - self.mean[:P])
        cov = self.cov[P:, P:] - gain @ self.cov[:P, P:]
        promp = _promp_class()(self.dims, self.n_basis)
        promp.from_weight_distribution(mean, 0.5 * (cov + cov.T))
        return _conditioned(promp, conditions, t)


class LinearFitBaseline:
    """The simplest model that uses gamma: at each phase of ``grid``, a least-squares fit of the demos'
    values on [1, gamma]. ``phases`` (N_i,), ``trajectories`` (N_i, D), ``params`` (n, P)."""

    name = "linear fit"

    def __init__(
        self,
        phases: list[np.ndarray],
        trajectories: list[np.ndarray],
        params: np.ndarray,
        grid: np.ndarray | None = None,
    ):
        self.grid = np.linspace(0.0, 1.0, 100) if grid is None else np.asarray(grid, dtype=float)
        coef = fit_on_params(phases, trajectories, params, self.grid)  # (1 + P, G, D)
        self.shape = coef.shape[1:]
        self.coef = coef.reshape(len(coef), -1)  # (1 + P, G * D)

    def predict(self, params: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The fitted trajectory (m, D) at phases ``t`` (m,) for gamma ``params`` (P,)."""
        y = (np.concatenate([[1.0], np.asarray(params, dtype=float)]) @ self.coef).reshape(self.shape)
        return resample(self.grid, y, np.asarray(t, dtype=float))


class ShiftedMeanBaseline:
    """The mean demo shifted to the observed points. ``phases`` (N_i,), ``trajectories`` (N_i, D); the mean
    is taken at the demos' phases where they share them, else at as many even phases as the longest has."""

    name = "shifted mean"

    def __init__(self, phases: list[np.ndarray], trajectories: list[np.ndarray]):
        same = all(len(p) == len(phases[0]) and np.array_equal(p, phases[0]) for p in phases)
        self.grid = np.asarray(phases[0], float) if same else np.linspace(0, 1, max(len(p) for p in phases))
        self.mean = np.mean([resample(p, y, self.grid) for p, y in zip(phases, trajectories, strict=True)], 0)

    def predict(self, conditions: list[Condition], t: np.ndarray) -> np.ndarray:
        """The mean demo (m, D) at phases ``t`` (m,) plus, per dim, the offsets of the points that observe
        it, interpolated linearly in phase and 0 at t = 1 unless a point there observes the dim."""
        t = np.asarray(t, dtype=float)
        mean = resample(self.grid, self.mean, t)
        for d in range(mean.shape[1]):
            knots = sorted(
                (float(tc), float(values[d]) - float(np.interp(tc, self.grid, self.mean[:, d])))
                for tc, values, mask in conditions
                if mask[d] > 0
            )
            if not knots:
                continue
            if knots[-1][0] < 1.0:
                knots.append((1.0, 0.0))
            mean[:, d] += np.interp(t, [k[0] for k in knots], [k[1] for k in knots])
        return mean


class DMPBaseline:
    """DMPs of the demos, conditioned by a start and a goal. ``imitate="nearest"``: one DMP per demo, and
    a condition runs the one whose demo starts (ends) nearest the given start (goal), i.e. the demo of the
    conditioned mode; ``"mean"``: one DMP of the mean demo (which averages the modes)."""

    name = "DMP"

    def __init__(
        self,
        phases: list[np.ndarray],
        trajectories: list[np.ndarray],
        n_weights: int = PROMP_BASIS,
        imitate: str = "nearest",
    ):
        from movement_primitives.dmp import DMP

        grid = np.asarray(phases[0], dtype=float)
        demos = [resample(p, y, grid) for p, y in zip(phases, trajectories, strict=True)]
        if imitate == "mean":
            demos = [np.mean(demos, axis=0)]
        elif imitate != "nearest":
            raise ValueError(f"imitate={imitate!r}: expected 'nearest' or 'mean'")
        self.demos = demos
        self.dmps = []
        for demo in demos:
            dmp = DMP(
                demo.shape[1], execution_time=1.0, dt=float(grid[1] - grid[0]), n_weights_per_dim=n_weights
            )
            dmp.imitate(grid, demo)
            self.dmps.append(dmp)

    def nearest(self, start: np.ndarray | None, goal: np.ndarray | None) -> int:
        """The demo starting nearest ``start`` and ending nearest ``goal`` (either may be None): its index."""
        cost = np.zeros(len(self.demos))
        for k, value in ((0, start), (-1, goal)):
            if value is not None:
                cost += [float(np.sum((d[k] - value) ** 2)) for d in self.demos]
        return int(np.argmin(cost))

    def predict(self, start: np.ndarray | None, goal: np.ndarray | None, t: np.ndarray) -> np.ndarray:
        """The rollout (m, D) at phases ``t`` from ``start`` to ``goal`` (None: the imitated demo's)."""
        i = self.nearest(start, goal)
        demo, dmp = self.demos[i], self.dmps[i]
        start = demo[0] if start is None else np.asarray(start, dtype=float)
        goal = demo[-1] if goal is None else np.asarray(goal, dtype=float)
        dmp.configure(start_y=start, goal_y=goal)
        times, y = dmp.open_loop(step_function=_dmp_steps())
        return resample(times / times[-1], y, np.asarray(t, dtype=float))


def _dmp_steps() -> str:
    """The package's compiled Euler steps where its extension is built (the same numbers), else Python's."""
    from movement_primitives.dmp._dmp import DMP_STEP_FUNCTIONS

    return "euler-cython" if "euler-cython" in DMP_STEP_FUNCTIONS else "euler"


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
        reg_covar: float = 1e-3,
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
        k = self.n_components = min(n_components, len(rows))
        mix = GaussianMixture(
            k, covariance_type="full", reg_covar=reg_covar, random_state=seed, n_init=3
        ).fit(z)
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
