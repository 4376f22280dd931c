"""How the loop conditions and halts (``LoopPolicy``) and how it reads its sensors (``SensorFilter``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cnmp_cli.data.format import offsets
from cnmp_cli.errors import CnmpError
from cnmp_cli.predict import Predictor
from cnmp_cli.sim.expert import CONTROL_HZ


@dataclass
class LoopPolicy:
    """How the loop conditions and halts.

    Time halting: thresholds on |prediction - measurement| / std (the data's std of each dim), for motor
    and sensor channels or per channel by name, and the longest halt before the run counts as failed.
    By default only the motor channels halt time: the sensors condition the plan, the arm must follow it.
    Sensor memory: besides the current reading, the last ``sensor_memory`` readings taken every
    ``sensor_memory_s`` seconds of phase stay in the conditioning set, so that what the sensors told
    (the weight that was carried) is not forgotten when they stop telling it (after the release).
    Experts (``model.experts`` > 1): the loop follows the most probable expert, re-decided each tick, with
    ``expert_hysteresis``."""

    motor: float = 0.3
    sensor: float = math.inf
    per_channel: dict[str, float] = field(default_factory=dict)
    max_halt_s: float = 4.0
    timeout_s: float = 600.0  # wall-clock bound on one run, whatever the halts
    sensor_smoothing_s: float = 0.1  # time constant of the low-pass on sensor channels used for conditioning
    sensor_median_ticks: int = 5  # a median over this many ticks before the low-pass drops contact spikes
    sensor_memory: int = 3
    sensor_memory_s: float = 0.5
    expert_hysteresis: float = 0.1  # experts: another expert takes over once its probability leads by this

    def next_expert(self, probs: np.ndarray, current: int | None) -> int:
        """The expert to follow this tick given each one's probability (K,): the most probable, but the
        ``current`` one stays until another leads it by ``expert_hysteresis`` (no chattering at a tie)."""
        best = int(np.argmax(probs))
        if current is None or probs[best] - probs[current] > self.expert_hysteresis:
            return best
        return current

    @classmethod
    def with_thresholds(cls, items: list[str], **settings) -> LoopPolicy:
        """A policy halting at ``motor=X``, ``sensor=X`` or ``CHANNEL=X`` (X >= 0, normalized units)."""
        policy = cls(**settings)
        for item in items:
            key, _, value = item.partition("=")
            try:
                number = float(value)
            except ValueError:
                raise CnmpError(f"--halt-threshold {item}: expected NAME=NUMBER") from None
            if not number >= 0:
                raise CnmpError(f"--halt-threshold {item}: expected a threshold >= 0 (normalized units)")
            if key in ("motor", "sensor"):
                setattr(policy, key, number)
            else:
                policy.per_channel[key] = number
        return policy


def check_policy(predictor: Predictor, halt: LoopPolicy, condition_on: str) -> None:
    """One error line for a policy the run's channels or the loop cannot take."""
    unknown = set(halt.per_channel) - {c.name for c in predictor.spec.sm_channels}
    if unknown:
        raise CnmpError(
            f"--halt-threshold: unknown channel {sorted(unknown)[0]!r}, expected one of "
            f"{', '.join(c.name for c in predictor.spec.sm_channels)}"
        )
    if condition_on not in ("sensors", "all"):
        raise CnmpError(f"--condition-on {condition_on}: expected sensors or all")
    if not 0 < halt.timeout_s < math.inf:
        raise CnmpError(f"--timeout {halt.timeout_s:g}: expected a number of seconds > 0")
    if not 0 <= halt.max_halt_s <= halt.timeout_s:
        raise CnmpError(
            f"--max-halt {halt.max_halt_s:g}: expected seconds in [0, --timeout {halt.timeout_s:g}]"
        )


class SensorFilter:
    """The sensor channels as the loop conditions on them: clipped to the range the training demos
    covered (a reading never seen in training carries no information the model can use), the median of
    the last ``median_ticks`` readings (a contact spike of a tick or two is dropped, not averaged in), then
    low-passed with time constant ``tau_s`` (so that a jerk of the arm does not read as a new load)."""

    def __init__(self, spec, tau_s: float, median_ticks: int = 5) -> None:
        self.spec = spec
        self.alpha = 1.0 - math.exp(-1.0 / (CONTROL_HZ * tau_s)) if tau_s > 0 else 1.0
        self.median_ticks = max(1, median_ticks)
        self.offsets = offsets(spec.sm_channels)
        self.recent: dict[str, list[np.ndarray]] = {}
        self.state: dict[str, np.ndarray] = {}

    def __call__(self, measured: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One tick: measured (name -> (dim,)) -> the filtered sensor channels (name -> (dim,))."""
        for k, c in enumerate(self.spec.sm_channels):
            if c.role != "sensor":
                continue
            value = np.asarray(measured[c.name], dtype=float)
            if self.spec.sm_range is not None:
                sl = slice(self.offsets[k], self.offsets[k + 1])
                value = np.clip(value, self.spec.sm_range[0, sl], self.spec.sm_range[1, sl])
            recent = (self.recent.get(c.name, []) + [value])[-self.median_ticks :]
            self.recent[c.name] = recent
            value = np.median(recent, axis=0)
            previous = self.state.get(c.name)
            self.state[c.name] = value if previous is None else previous + self.alpha * (value - previous)
        return dict(self.state)
