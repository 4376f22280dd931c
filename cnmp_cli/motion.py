"""Motion profiles that the simulator's scripted experts and the synthetic tasks share (a leaf module:
it imports nothing of the package)."""

from __future__ import annotations

import numpy as np


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 10s^3 - 15s^4 + 6s^5 on s in [0, 1]: zero velocity, acceleration at the ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)
