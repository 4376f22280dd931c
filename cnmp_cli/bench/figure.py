"""One measured figure and the timer every suite uses."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class Figure:
    """One measured figure: median and spread of ``values`` (seconds, or a rate), and its baseline."""

    name: str
    unit: str
    values: list[float]
    baseline: str = ""
    baseline_values: list[float] | None = None
    higher_is_better: bool = False
    note: str = ""

    @property
    def median(self) -> float:
        return float(np.median(self.values))

    @property
    def ratio(self) -> float | None:
        """How many times better than the baseline (speed-up, or rate ratio)."""
        if not self.baseline_values:
            return None
        base = float(np.median(self.baseline_values))
        return self.median / base if self.higher_is_better else base / self.median

    def to_json(self) -> dict:
        return {**asdict(self), "median": self.median, "ratio": self.ratio}


def timed(fn: Callable[[], object], repeats: int, inner: int) -> list[float]:
    """Seconds per call of ``fn``: ``repeats`` medians-to-be, each the mean over ``inner`` calls."""
    fn()  # warm up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner)
    return out
