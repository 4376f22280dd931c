"""The statistics that map the user's units to the network's and back, and their application.

Each SM dim and each task parameter is standardized with its mean and std over the training demos. A dim's
std is floored at 5 % of the largest std of its channel (an almost constant joint would otherwise turn tiny
deviations into huge normalized errors); a constant dim keeps std 1. With task parameters, the mean may
follow, at each phase, the least-squares linear fit of the demos on gamma (``with_param_trend``), so that the
network predicts what a linear model of gamma leaves over; without parameters, it may follow the mean demo
(``model.prior``). Shapes: D SM dims, P parameters, K phase knots.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cnmp_cli.model.linear import fit_on_params

STD_FLOOR = 0.05  # of the largest std within the same channel
TREND_KNOTS = 101  # phases in [0, 1] at which the linear fit on gamma is made


@dataclass
class Normalizer:
    """``sm_mean``/``sm_std`` (D,) and ``param_mean``/``param_std`` (P,), float32; ``trend_coef``
    (K, 1 + P, D) at the phases ``linspace(0, 1, K)``: the linear fit's intercept less ``sm_mean`` (row 0)
    and its change of each SM dim per unit of normalized gamma (rows 1..), or None."""

    sm_mean: np.ndarray
    sm_std: np.ndarray
    param_mean: np.ndarray
    param_std: np.ndarray
    trend_coef: np.ndarray | None = None
    _last_table: tuple = field(default=(None, None, None), init=False, repr=False, compare=False)

    @classmethod
    def fit(cls, sm: np.ndarray, channel_offsets: np.ndarray, params: np.ndarray | None) -> Normalizer:
        """Statistics of SM samples ``sm`` (N, D) whose channels start at ``channel_offsets`` (K + 1,) and of
        task parameters ``params`` (J, P) (None: no parameters)."""
        sm_mean, sm_std = sm.mean(0), sm.std(0)
        for start, stop in zip(channel_offsets[:-1], channel_offsets[1:], strict=True):
            block = sm_std[start:stop]
            sm_std[start:stop] = np.maximum(block, STD_FLOOR * block.max())
        if params is not None and params.shape[-1]:
            p_mean, p_std = params.mean(0), params.std(0)
        else:
            p_mean = p_std = np.zeros(0, dtype=np.float32)
        return cls(_f32(sm_mean), _floor(sm_std), _f32(p_mean), _floor(p_std))

    def with_param_trend(
        self, phases: list[np.ndarray], paths: list[np.ndarray], params: np.ndarray | None
    ) -> Normalizer:
        """This normalization with ``trend_coef`` fitted to J demos: ``phases`` (N_j,) in [0, 1], ``paths``
        (N_j, D) in the user's units, ``params`` (J, P): at each knot, the least-squares fit of the demos'
        values on [1, normalized gamma] (the fit of §7.4's ``LinearFitBaseline``); ``params`` None: on [1],
        the demos' mean at each knot (``model.prior``), each parameter's slope 0.

        A ReLU network extrapolates a trajectory's dependence on gamma poorly beyond the demonstrated range
        (on §7.4 it bends back), and fits a whole trajectory less precisely than a small correction; with
        the linear fit taken out it only has to learn what that fit leaves over."""
        gamma = np.zeros((len(paths), 0)) if params is None else self.params(params)
        coef = fit_on_params(phases, paths, gamma, np.linspace(0.0, 1.0, TREND_KNOTS))
        missing = len(self.param_mean) - gamma.shape[1]  # parameters the mean leaves out: slopes of 0
        coef = np.concatenate([coef, np.zeros((missing, *coef.shape[1:]))])
        coef[0] -= self.sm_mean
        return Normalizer(
            self.sm_mean, self.sm_std, self.param_mean, self.param_std, _f32(coef.transpose(1, 0, 2))
        )

    def trend(self, t: np.ndarray | float | None, gamma: np.ndarray | None) -> np.ndarray | float:
        """The linear fit less ``sm_mean`` (..., D) at phases ``t`` (...,) for ``gamma`` (P,) in network
        units; 0 without a fitted ``trend_coef``."""
        if self.trend_coef is None:
            return 0.0
        if gamma is None and self.trend_coef.shape[1] == 1:  # the mean demo's: no parameters
            gamma = np.zeros(0, dtype=np.float32)
        if t is None or gamma is None:
            raise ValueError("this normalization depends on the phase and gamma: pass both")
        at_knots, step = self._knot_table(gamma)
        last = len(at_knots) - 1
        if np.ndim(t) == 0:  # one phase (a control tick's observation): no array arithmetic on t
            x = min(max(float(t), 0.0), 1.0) * last
            k = min(int(x), last - 1)
            return at_knots[k] + np.float32(x - k) * step[k]
        x = np.asarray(t, dtype=np.float32) * np.float32(last)
        x = np.minimum(np.maximum(x, 0.0, out=x), last, out=x)
        k = np.minimum(x.astype(np.intp), last - 1)
        return at_knots[k] + (x - k)[..., None] * step[k]

    def _knot_table(self, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The trend for gamma at the knots (K, D) and its change to the next knot (K - 1, D), float32; the
        last one is kept (with the coefficients and gamma it was made from), as a control loop asks for the
        same gamma at every tick."""
        key = np.asarray(gamma, dtype=np.float32).tobytes()
        coef, cached_key, table = self._last_table
        if coef is not self.trend_coef or cached_key != key:
            design = np.concatenate([[1.0], np.asarray(gamma, dtype=np.float64).reshape(-1)])
            at_knots = (design @ self.trend_coef).astype(np.float32)
            table = (at_knots, np.diff(at_knots, axis=0))
            self._last_table = (self.trend_coef, key, table)
        return table

    def sm(
        self, values: np.ndarray, t: np.ndarray | None = None, gamma: np.ndarray | None = None
    ) -> np.ndarray:
        """SM values (..., D) in the user's units at phases ``t`` (...,) with gamma (P,) in network units
        -> network units (``t`` and ``gamma`` are needed with a ``trend_coef`` only)."""
        return ((values - self.sm_mean - self.trend(t, gamma)) / self.sm_std).astype(np.float32)

    def sm_back(
        self, mu: np.ndarray, sigma: np.ndarray, t: np.ndarray | None = None, gamma: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """A predicted mean and std (..., D) in network units at phases ``t`` (...,) -> the user's units."""
        return mu * self.sm_std + self.sm_mean + self.trend(t, gamma), sigma * self.sm_std

    def params(self, gamma: np.ndarray) -> np.ndarray:
        """Task parameters (..., P) in the user's units -> network units."""
        return ((np.asarray(gamma) - self.param_mean) / self.param_std).astype(np.float32)

    def shape_error(self, sm_dim: int, param_dim: int) -> str:
        """What does not fit a model of ``sm_dim`` SM dims and ``param_dim`` parameters ("" if all does)."""
        expected = {
            "sm_mean": (sm_dim,),
            "sm_std": (sm_dim,),
            "param_mean": (param_dim,),
            "param_std": (param_dim,),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                return f"{name} has shape {getattr(self, name).shape}, expected {shape}"
        coef = self.trend_coef
        if coef is not None and (
            coef.ndim != 3 or len(coef) < 2 or coef.shape[1:] != (1 + param_dim, sm_dim)
        ):
            return f"trend_coef has shape {coef.shape}, expected (knots >= 2, {1 + param_dim}, {sm_dim})"
        return ""

    def to_json(self) -> dict:
        data = {k: getattr(self, k).tolist() for k in ("sm_mean", "sm_std", "param_mean", "param_std")}
        if self.trend_coef is not None:
            data["trend_coef"] = self.trend_coef.tolist()
        return data

    @classmethod
    def from_json(cls, data: dict) -> Normalizer:
        keys = ("sm_mean", "sm_std", "param_mean", "param_std")
        unknown = sorted(set(data) - {*keys, "trend_coef"})
        if unknown:  # e.g. a version's trend that this one would silently leave out
            raise ValueError(f"unknown normalization keys {unknown}")
        coef = data.get("trend_coef")
        return cls(
            *(np.asarray(data[k], dtype=np.float32) for k in keys),
            None if coef is None else np.asarray(coef, dtype=np.float32),
        )


def _f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _floor(std: np.ndarray) -> np.ndarray:
    """A std of (almost) zero becomes 1: a constant dim is left as it is."""
    return np.where(std > 1e-6, std, 1.0).astype(np.float32)
