"""The development suite of ``cnmp bench generality``: demonstration sets of different character, each a
demo file with train / valid / test masks, made here from a seed (nothing is downloaded).

Synthetic families stress what users' data has: new starts and goals of one shape, via-points, time warps
and varying speed, noise, 1 to 7 dimensions, two modes, few demos (3, 6, 10), a sensor or a task
parameter that decides the shape. On top of its family's shape, every synthetic demo's motor channels
carry what a person's demonstrations have: a smooth deviation of its own (a few low harmonics over the
demo, ``DEVIATION``) and noise on each sample (``NOISE``), so that no baseline is exact. The thesis's own
synthetic tasks are recorded at a user's size, and their motor channels varied in the same way. Each
demo is drawn (and a recorded one varied) from its own generator (seed, set, split, index), so a set is
the same on every machine. (The LASA handwriting set is left out of the suite on purpose: it is an
independent check of what the suite teaches.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import Channel, Demo, DemoWriter, load_demos

SAMPLES = 100  # per synthetic demo, unless the family varies its length
VALID, TEST = 5, 10  # demos of each synthetic set's valid and test splits
SPLIT_STREAMS = {"train": 0, "valid": 1, "test": 2}
DEVIATION = 0.03  # std of each motor dim's smooth deviation per demo (the sets span about 1 unit)
NOISE = 0.005  # std of each motor sample's noise
HARMONICS = 3  # the deviation's: sin(k pi s + phase_k), k = 1..3, of std DEVIATION / k

Drawn = tuple[np.ndarray, dict[str, np.ndarray], np.ndarray | None]  # t (N,), obs {name: (N, d)}, params


def _bump(t: np.ndarray) -> np.ndarray:
    return np.sin(np.pi * t) + 0.3 * np.sin(3 * np.pi * t)


def _min_jerk(t: np.ndarray) -> np.ndarray:
    return 10 * t**3 - 15 * t**4 + 6 * t**5


def _t(n: int = SAMPLES) -> np.ndarray:
    return np.linspace(0.0, 2.0, n)


def start_offsets(rng) -> Drawn:
    """One 2-D shape started elsewhere, the offset fading out (what the shifted mean assumes)."""
    t = _t()
    s = t / t[-1]
    offset = rng.uniform(-0.3, 0.3, 2)
    return t, {"pos": np.stack([s, _bump(s)], 1) + offset * (1 - s)[:, None]}, None


def start_goal(rng) -> Drawn:
    """One 2-D shape between a new start and a new goal, blended by a minimum-jerk profile."""
    t = _t()
    s = t / t[-1]
    start, goal = rng.uniform(-0.3, 0.3, 2), rng.uniform(0.7, 1.3, 2)
    w = _min_jerk(s)[:, None]
    base = np.stack([np.zeros_like(s), 0.5 * np.sin(np.pi * s)], 1)
    return t, {"pos": base + start * (1 - w) + goal * w}, None


def via_point(rng) -> Drawn:
    """2-D reaches from the origin to (1, 0) through a via point at half time whose height varies."""
    t = _t()
    s = t / t[-1]
    height = rng.uniform(-0.6, 0.6)
    y = height * np.sin(np.pi * s) ** 2
    return t, {"pos": np.stack([_min_jerk(s), y], 1)}, None


def amplitude_1d(rng) -> Drawn:
    """1-D: two harmonics of random weights."""
    t = _t()
    s = t / t[-1]
    a, b = rng.uniform(0.5, 1.5), rng.uniform(-0.5, 0.5)
    return t, {"q": (a * np.sin(np.pi * s) + b * np.sin(2 * np.pi * s))[:, None]}, None


def time_warp(rng) -> Drawn:
    """2-D: one shape at a random speed profile (a monotone warp of time) and length (60-140 samples)."""
    n = int(rng.integers(60, 141))
    t = np.linspace(0.0, rng.uniform(1.0, 3.0), n)
    s = (t / t[-1]) ** rng.uniform(0.6, 1.6)
    return t, {"pos": np.stack([s, _bump(s)], 1)}, None


def noisy_3d(rng) -> Drawn:
    """3-D: a shape of random amplitude, each sample with noise of sd 0.03."""
    t = _t()
    s = t / t[-1]
    a = rng.uniform(0.6, 1.4)
    clean = np.stack([s, a * np.sin(np.pi * s), 0.5 * a * np.cos(np.pi * s)], 1)
    return t, {"pos": clean + rng.normal(0.0, 0.03, clean.shape)}, None


def seven_dof(rng) -> Drawn:
    """7 joints driven by two latent variables, nonlinearly (a different phase and gain per joint)."""
    t = _t()
    s = t / t[-1]
    u, v = rng.uniform(-1, 1, 2)
    joints = [
        0.5 * np.sin(np.pi * s * (1 + 0.2 * j) + u) * (1 + 0.5 * v * np.cos(j)) + 0.1 * j * s
        for j in range(7)
    ]
    return t, {"joints": np.stack(joints, 1)}, None


def two_modes(rng) -> Drawn:
    """2-D: around an obstacle at (0.5, 0), above or below (one mode each), from a jittered start."""
    t = _t()
    s = t / t[-1]
    side = 1.0 if rng.random() < 0.5 else -1.0
    start = rng.uniform(-0.1, 0.1)
    y = start * (1 - s) + side * rng.uniform(0.3, 0.5) * np.sin(np.pi * s)
    return t, {"pos": np.stack([s, y], 1)}, None


def nonlinear_start(rng) -> Drawn:
    """2-D: the start's height decides the shape's size and its peak's timing, nonlinearly."""
    t = _t()
    s = t / t[-1]
    start = rng.uniform(-0.5, 0.5)
    peak = 0.5 + 0.3 * start
    y = start * (1 - s) + (0.3 + 2 * start**2) * np.exp(-((s - peak) ** 2) / 0.02)
    return t, {"pos": np.stack([s, y], 1)}, None


def sensor_load(rng) -> Drawn:
    """A 2-D motion and a load sensed as a constant force: the load decides the lift, as a saturation."""
    t = _t()
    s = t / t[-1]
    load = rng.uniform(2.0, 12.0)
    lift = np.tanh(load / 6.0)
    pos = np.stack([s, lift * np.sin(np.pi * s)], 1)
    return t, {"pos": pos, "force": np.full((len(t), 1), load)}, None


def goal_parameter(rng) -> Drawn:
    """2-D: a task parameter gamma (given, not observed) decides a via point's height as gamma^2."""
    t = _t()
    s = t / t[-1]
    gamma = rng.uniform(-1.0, 1.0)
    y = gamma**2 * np.sin(np.pi * s) - 0.3 * gamma * s
    return t, {"pos": np.stack([_min_jerk(s), y], 1)}, np.array([gamma])


@dataclass(frozen=True)
class SyntheticSet:
    """A synthetic family drawn ``train`` times for training (and VALID, TEST times for the others)."""

    name: str
    draw: Callable[[np.random.Generator], Drawn]
    train: int = 10

    @property
    def description(self) -> str:
        return (self.draw.__doc__ or "").strip()


SYNTHETIC = [
    SyntheticSet("start-offsets", start_offsets, 6),
    SyntheticSet("start-goal", start_goal),
    SyntheticSet("via-point", via_point),
    SyntheticSet("amplitude-1d", amplitude_1d),
    SyntheticSet("amplitude-1d-few", amplitude_1d, 3),
    SyntheticSet("time-warp", time_warp),
    SyntheticSet("noisy-3d", noisy_3d),
    SyntheticSet("seven-dof", seven_dof),
    SyntheticSet("two-modes", two_modes),
    SyntheticSet("nonlinear-start", nonlinear_start, 6),
    SyntheticSet("sensor-load", sensor_load),
    SyntheticSet("goal-parameter", goal_parameter),
]
RECORDED = {  # the thesis's synthetic tasks, recorded at a user's size: (training demos, valid, test)
    "obstacle2d": (20, VALID, TEST),
    "tanh-blend": (10, VALID, TEST),
}


def _roles(name: str) -> str:
    return "sensor" if name == "force" else "motor"


def _varied(rng: np.random.Generator, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (N, d) at times ``t`` (N,) with one demo's smooth deviation and its sample noise."""
    s = (t - t[0]) / (t[-1] - t[0])
    k = np.arange(1, HARMONICS + 1)
    amplitude = rng.normal(0.0, DEVIATION, (HARMONICS, values.shape[1])) / k[:, None]
    phase = rng.uniform(0.0, 2 * np.pi, (HARMONICS, values.shape[1]))
    smooth = np.einsum("kd,nkd->nd", amplitude, np.sin(np.pi * k[None, :, None] * s[:, None, None] + phase))
    return values + smooth + rng.normal(0.0, NOISE, values.shape)


def write_synthetic(spec: SyntheticSet, path: Path, seed: int = 0) -> Path:
    """``spec``'s demo file at ``path``: its train, valid and test demos, each drawn from (seed, set, split,
    index)."""
    key = sum(map(ord, spec.name))  # a number of the set's name, the same on every machine
    first = spec.draw(np.random.default_rng([seed, key, 0, 0]))
    channels = [Channel(n, a.shape[1], _roles(n)) for n, a in first[1].items()]
    if first[2] is not None:
        channels.append(Channel("gamma", len(first[2]), "param"))
    path.parent.mkdir(parents=True, exist_ok=True)
    plan = [
        (split, i) for split, n in (("train", spec.train), ("valid", VALID), ("test", TEST)) for i in range(n)
    ]
    with DemoWriter(path, channels, {"name": f"suite-{spec.name}"}) as writer:
        for index, (split, i) in enumerate(
            plan[writer.count :], start=writer.count
        ):  # resumed where it stopped
            rng = np.random.default_rng([seed, key, SPLIT_STREAMS[split], i])
            t, obs, params = spec.draw(rng)
            obs = {
                n: np.asarray(_varied(rng, t, a) if _roles(n) == "motor" else a, dtype=np.float32)
                for n, a in obs.items()
            }
            writer.append(Demo(f"demo_{index}", t, obs, params), split)
    return path


def write_recorded(task: str, path: Path, seed: int = 0) -> Path:
    """The thesis task ``task`` recorded at ``RECORDED``'s size (into ``<path stem>.recorded.h5``, resumed
    if begun), written to ``path`` with the motor channels of each demo varied as a synthetic set's are:
    the scripted demonstrator draws noise-free paths, which a linear-Gaussian baseline conditions exactly."""
    from cnmp_cli.record import record

    train, valid, test = RECORDED[task]
    recorded = path.with_name(f"{path.stem}.recorded.h5")
    record(task, recorded, n_demos=train, n_valid=valid, n_test=test, seed=seed)
    source = load_demos(recorded)
    task_json = {**source.task, "suite_variation": {"deviation": DEVIATION, "noise": NOISE}}
    key = sum(map(ord, task))
    split_of = {name: split for split, names in source.masks.items() for name in names}
    with DemoWriter(path, source.channels, task_json, source.env_args) as writer:
        for index, demo in enumerate(source.demos[writer.count :], start=writer.count):  # resumed
            rng = np.random.default_rng([seed, key, SPLIT_STREAMS[split_of[demo.name]], index])
            obs = {
                c.name: np.asarray(_varied(rng, demo.t, demo.obs[c.name]), dtype=np.float32)
                if c.role == "motor"
                else demo.obs[c.name]
                for c in source.channels
                if c.role != "param"  # gamma is the demo's params
            }
            writer.append(replace(demo, obs=obs), split_of[demo.name])
    return path
