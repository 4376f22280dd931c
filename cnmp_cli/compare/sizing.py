"""The baselines of ``cnmp compare``, each at its best: a family of settings per method, and the setting
that predicts the training demos best by leave-one-out (each held out in turn, the rest fitted, the held-out
demo conditioned as the comparison conditions its demos), never by the demos it is compared on.

A fitted baseline is a function ``(conditions, t (m,), params (P,) | None) -> mean (m, D)``; conditions are
the baselines' ``(t, values (D,), mask (D,))``. ``Family.admits`` says whether a method can use a
conditioning at all (a DMP needs the start).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cnmp_cli.baselines import (
    Condition,
    ContextualProMPBaseline,
    DMPBaseline,
    GMRBaseline,
    LinearFitBaseline,
    ProMPBaseline,
    ShiftedMeanBaseline,
)

Fitted = Callable[[list[Condition], np.ndarray, np.ndarray | None], np.ndarray]
LOO_FOLDS = 20  # at most this many training demos are held out in turn (a seeded choice of them)


@dataclass
class Demos:
    """Demos as the baselines see them: ``phases`` [(N_i,)], ``paths`` [(N_i, D)] of every SM dim in the
    model's order, ``params`` (n, P) or None."""

    phases: list[np.ndarray]
    paths: list[np.ndarray]
    params: np.ndarray | None

    def without(self, i: int) -> Demos:
        keep = [j for j in range(len(self.paths)) if j != i]
        params = None if self.params is None else self.params[keep]
        return Demos([self.phases[j] for j in keep], [self.paths[j] for j in keep], params)


@dataclass
class Family:
    """A baseline method: its settings to choose from (the first is its default) and how to fit one."""

    name: str
    settings: list[dict]
    fit: Callable[[Demos, dict], Fitted]
    needs_start: bool = False
    needs_params: bool = False

    def admits(self, fractions: list[float] | None, has_params: bool) -> bool:
        """Whether the method can use this conditioning (``fractions`` None: random points) and data."""
        if self.needs_params and not has_params:
            return False
        return not self.needs_start or (fractions is not None and 0.0 in fractions)


def _shifted_mean(demos: Demos, setting: dict) -> Fitted:
    model = ShiftedMeanBaseline(demos.phases, demos.paths)
    return lambda conditions, t, params: model.predict(conditions, t)


def _promp(demos: Demos, setting: dict) -> Fitted:
    model = ProMPBaseline(demos.phases, demos.paths, n_basis=setting["basis"])
    return lambda conditions, t, params: model.predict(conditions, t)[0]


def _contextual_promp(demos: Demos, setting: dict) -> Fitted:
    model = ContextualProMPBaseline(demos.phases, demos.paths, demos.params, n_basis=setting["basis"])
    return lambda conditions, t, params: model.predict(conditions, t, params)[0]


def _dmp(demos: Demos, setting: dict) -> Fitted:
    model = DMPBaseline(demos.phases, demos.paths, n_weights=setting["weights"], imitate=setting["imitate"])

    def predict(conditions, t, params):  # the first point is the start (``admits``); the last, if at t = 1
        first, last = min(conditions, key=lambda c: c[0]), max(conditions, key=lambda c: c[0])
        return model.predict(first[1], last[1] if last[0] >= 1.0 - 1e-9 else None, t)

    return predict


def _gmr(demos: Demos, setting: dict) -> Fitted:
    model = GMRBaseline(
        demos.phases,
        demos.paths,
        demos.params,
        n_components=setting["components"],
        grid=setting["grid"],
        reg_covar=setting["reg"],
    )
    return lambda conditions, t, params: model.predict(conditions, t, params)


def _linear_fit(demos: Demos, setting: dict) -> Fitted:
    model = LinearFitBaseline(demos.phases, demos.paths, demos.params)
    return lambda conditions, t, params: model.predict(params, t)


def _grid(**values: list) -> list[dict]:
    return [dict(zip(values, combo, strict=True)) for combo in itertools.product(*values.values())]


FAMILIES = [
    Family("shifted mean", [{}], _shifted_mean),
    Family("ProMP", _grid(basis=[31, 5, 10, 20]), _promp),
    Family("DMP", _grid(imitate=["mean", "nearest"], weights=[31, 10]), _dmp, needs_start=True),
    Family("GMR", _grid(components=[2, 1, 3], grid=[25, 10, 50], reg=[1e-3, 1e-2, 1e-1]), _gmr),
    Family("linear fit", [{}], _linear_fit, needs_params=True),
    Family("contextual ProMP", _grid(basis=[31, 5, 10, 20]), _contextual_promp, needs_params=True),
]


def setting_text(setting: dict) -> str:
    """``basis=10`` for a setting; '' for a method without one."""
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in setting.items())


@dataclass
class Sized:
    """A baseline fitted on all training demos with its chosen setting, the settings tried and the
    leave-one-out error of each (None where there was nothing to choose or too few demos to hold one out)."""

    family: Family
    setting: dict
    tried: list[dict]
    loo_errors: list[float] | None
    predict: Fitted


def size(
    family: Family,
    demos: Demos,
    condition: Callable[[int], tuple[list[Condition], np.ndarray]],
    seed: int = 0,
    tries: int | None = None,
) -> Sized:
    """``family`` at its best on ``demos``: each setting's mean error over held-out training demos
    (``condition(i)``: demo i's conditions and the phases (N_i,) to predict at), the lowest chosen (ties:
    the earlier setting); with fewer than 3 demos (a fold would fit one), its default setting. ``tries``:
    only the first so many settings (a smoke run)."""
    n = len(demos.paths)
    settings = [s for s in family.settings if s.get("components", 0) < n][:tries]  # a GMR component per demo
    if n < 3 or len(settings) == 1:
        return Sized(family, settings[0], settings[:1], None, family.fit(demos, settings[0]))
    folds = np.arange(n)
    if n > LOO_FOLDS:
        folds = np.sort(np.random.default_rng(seed).choice(n, LOO_FOLDS, replace=False))
    errors = []
    for setting in settings:
        fold_errors = []
        for i in folds:
            fitted = family.fit(demos.without(i), setting)
            conditions, t = condition(int(i))
            params = None if demos.params is None else demos.params[i]
            fold_errors.append(float(np.abs(fitted(conditions, t, params) - demos.paths[i]).mean()))
        errors.append(float(np.mean(fold_errors)) if np.all(np.isfinite(fold_errors)) else float("inf"))
    best = int(np.argmin(errors))
    return Sized(family, settings[best], settings, errors, family.fit(demos, settings[best]))
