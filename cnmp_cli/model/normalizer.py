"""The statistics that map the user's units to the network's and back, and their application.

Each SM dim and each task parameter is standardized with its mean and std over the training demos. A dim's
std is floored at 5 % of the largest std of its channel (an almost constant joint would otherwise turn tiny
deviations into huge normalized errors); a constant dim keeps std 1. Shapes: D SM dims, P parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STD_FLOOR = 0.05  # of the largest std within the same channel


@dataclass
class Normalizer:
    """``sm_mean``/``sm_std`` (D,) and ``param_mean``/``param_std`` (P,), float32."""

    sm_mean: np.ndarray
    sm_std: np.ndarray
    param_mean: np.ndarray
    param_std: np.ndarray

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

    def sm(self, values: np.ndarray) -> np.ndarray:
        """SM values (..., D) in the user's units -> network units."""
        return ((values - self.sm_mean) / self.sm_std).astype(np.float32)

    def sm_back(self, mu: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A predicted mean and std (..., D) in network units -> the user's units."""
        return mu * self.sm_std + self.sm_mean, sigma * self.sm_std

    def params(self, gamma: np.ndarray) -> np.ndarray:
        """Task parameters (..., P) in the user's units -> network units."""
        return ((np.asarray(gamma) - self.param_mean) / self.param_std).astype(np.float32)

    def to_json(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("sm_mean", "sm_std", "param_mean", "param_std")}

    @classmethod
    def from_json(cls, data: dict) -> Normalizer:
        keys = ("sm_mean", "sm_std", "param_mean", "param_std")
        return cls(*(np.asarray(data[k], dtype=np.float32) for k in keys))


def _f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _floor(std: np.ndarray) -> np.ndarray:
    """A std of (almost) zero becomes 1: a constant dim is left as it is."""
    return np.where(std > 1e-6, std, 1.0).astype(np.float32)
