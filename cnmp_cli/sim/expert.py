"""Scripted experts: key poses by IK, minimum-jerk joint-space motion between them, executed physically
through the PD controller and recorded at the control rate from the simulation as measured."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cnmp_cli.motion import min_jerk
from cnmp_cli.sim.world import ARM_SPEED_LIMITS, PHYSICS_HZ, World

CONTROL_HZ = 30
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ


@dataclass
class Recording:
    """What the sensors measured at each control tick (``read``: channel name -> (dim,), the task's
    channel table), what was commanded, and whether a watched body was touched."""

    read: Callable[[], dict[str, np.ndarray]]
    t: list[float] = field(default_factory=list)
    samples: list[dict[str, np.ndarray]] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)  # (7,) commanded joints + finger target
    watch: list[int] = field(default_factory=list)  # bodies that the robot or its load must not touch
    touched: bool = False
    hooks: list[Callable[[World, int], None]] = field(default_factory=list)  # called at every tick

    def sample(self, world: World) -> None:
        self.touched = self.touched or any(world.hand_touches(body) for body in self.watch)
        for hook in self.hooks:
            hook(world, len(self.t))
        self.t.append(len(self.t) / CONTROL_HZ)
        self.samples.append(self.read())
        self.actions.append(np.append(world.q_command, world.finger_command))

    def channel(self, name: str) -> np.ndarray:
        """One channel over the ticks, (N, dim)."""
        return np.asarray([s[name] for s in self.samples])


def segment_duration(
    q_from: np.ndarray, q_to: np.ndarray, speed_fraction: float = 0.35, minimum: float = 0.4
) -> float:
    """Seconds for a minimum-jerk move whose peak joint speed is ``speed_fraction`` of the UR10's limits
    (a minimum-jerk profile peaks at 1.875 times its mean speed)."""
    return max(minimum, float(np.max(np.abs(q_to - q_from) / (ARM_SPEED_LIMITS * speed_fraction))) * 1.875)


def move(
    world: World,
    q_to: np.ndarray,
    recording: Recording,
    duration: float | None = None,
    fingers: float | None = None,
    hold_for=None,
) -> None:
    """Drive the PD setpoint along a minimum-jerk path to ``q_to`` (6,) in ``duration`` s, recording at
    the control rate. ``fingers`` moves the finger target with it; ``hold_for`` is a body to grasp as soon as
    both fingers touch it."""
    q_from = world.q_command.copy()
    f_from = world.finger_command
    duration = segment_duration(q_from, q_to) if duration is None else duration
    ticks = max(1, int(round(duration * CONTROL_HZ)))
    s = _substep_phases(ticks)  # (ticks, SUBSTEPS)
    setpoints = q_from + (q_to - q_from) * s[..., None]  # (ticks, SUBSTEPS, 6)
    finger_path = None if fingers is None else (f_from + (fingers - f_from) * s).tolist()
    for tick in range(ticks):
        for sub in range(SUBSTEPS):
            world.command(setpoints[tick, sub], None if finger_path is None else finger_path[tick][sub])
            world.step()
            if hold_for is not None and world.held is None:
                world.grasp(hold_for)
        recording.sample(world)


def _substep_phases(ticks: int) -> np.ndarray:
    """The minimum-jerk phase (ticks, SUBSTEPS) at every physics step of a ``ticks``-tick motion."""
    fraction = (np.arange(ticks)[:, None] + np.arange(1, SUBSTEPS + 1)[None, :] / SUBSTEPS) / ticks
    return min_jerk(fraction)


def move_through(
    world: World,
    waypoints: np.ndarray,
    recording: Recording,
    speed_fraction: float = 0.35,
    duration: float | None = None,
) -> None:
    """One smooth motion through joint-space ``waypoints`` (K, 6): a minimum-jerk timing of the whole
    piecewise-linear path, so the arm does not stop at each waypoint. ``duration`` (s) overrides the
    timing from ``speed_fraction`` of the speed limits."""
    path = np.vstack([world.q_command, waypoints])
    lengths = np.max(np.abs(np.diff(path, axis=0)) / (ARM_SPEED_LIMITS * speed_fraction), axis=1)
    arrive = np.concatenate([[0.0], np.cumsum(lengths)]) / max(lengths.sum(), 1e-9)  # (K+1,) in [0, 1]
    duration = max(0.4, float(lengths.sum()) * 1.875) if duration is None else duration
    ticks = max(1, int(round(duration * CONTROL_HZ)))
    s = _substep_phases(ticks)
    setpoints = np.stack([np.interp(s, arrive, path[:, j]) for j in range(path.shape[1])], axis=-1)
    for tick in range(ticks):
        for sub in range(SUBSTEPS):
            world.command(setpoints[tick, sub])
            world.step()
        recording.sample(world)


def settle(world: World, recording: Recording, seconds: float, hold_for=None) -> None:
    """Hold the setpoint for ``seconds``, recording (and grasping ``hold_for`` on contact)."""
    move(world, world.q_command.copy(), recording, seconds, hold_for=hold_for)
