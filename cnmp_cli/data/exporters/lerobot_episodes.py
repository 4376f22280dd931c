"""Each demo as an ``Episode`` on a LeRobot dataset's one fixed clock: kept when its steps are already 1/fps,
resampled otherwise; image channels as (N, H, W, 3) RGB frames."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cnmp_cli.data.format import Channel, Demo, DemoSet
from cnmp_cli.data.importers.resampling import nearest_indices
from cnmp_cli.errors import CnmpError

REGULAR_TOLERANCE_S = 1e-4  # a demo is regular when each step is 1/fps within this (or 0.1 % of a step)


@dataclass
class Episode:
    """One demo on the dataset's clock: ``t`` (N,) s from 0, ``obs`` by channel, ``actions`` (N, A)."""

    t: np.ndarray
    obs: dict[str, np.ndarray]
    actions: np.ndarray | None
    t0: float
    resampled: bool


def median_rate(demo_set: DemoSet) -> float:
    """1 / the median step of all demos' ``t``, as an int when it is one (within 1e-6)."""
    steps = np.concatenate([np.diff(d.t) for d in demo_set.demos])
    rate = 1.0 / float(np.median(steps))
    return int(round(rate)) if abs(rate - round(rate)) <= 1e-6 * rate else rate


def checked_fps(fps: float) -> float:
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or fps <= 0:
        raise CnmpError(f"fps {fps!r}: expected a positive number of frames per second")
    return int(fps) if float(fps).is_integer() else float(fps)


def on_clock(demo_set: DemoSet, demo: Demo, fps: float) -> Episode:
    """``demo`` with times from 0 at ``fps``: as it is when regular, resampled otherwise."""
    t = demo.t - demo.t[0]
    step = 1.0 / fps
    obs = {ch.name: rgb_frames(demo_set, demo, ch) if ch.role == "image" else demo.obs[ch.name]
           for ch in demo_set.channels if ch.role != "param"}  # fmt: skip
    if np.all(np.abs(np.diff(t) - step) <= min(REGULAR_TOLERANCE_S, 1e-3 * step)):
        return Episode(t, obs, demo.actions, float(demo.t[0]), False)
    n = int(math.floor(t[-1] * fps + 1e-9)) + 1
    if n < 2:
        raise CnmpError(
            f"{demo_set.path}: {demo.name} lasts {t[-1]:.6g} s, less than two frames at {fps} fps; "
            "choose a higher fps"
        )
    clock = np.arange(n) / fps
    obs = {name: resampled(t, clock, array) for name, array in obs.items()}
    actions = None if demo.actions is None else resampled(t, clock, demo.actions)
    return Episode(clock, obs, actions, float(demo.t[0]), True)


def resampled(t: np.ndarray, clock: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (N, ...) at times ``t`` (N,) on ``clock`` (M,): uint8 images by the nearest sample, numbers
    linearly, (M, ...)."""
    if values.dtype == np.uint8:
        return values[nearest_indices(t, clock)]
    flat = values.reshape(len(t), -1)
    out = np.stack([np.interp(clock, t, column) for column in flat.T], axis=1)
    return out.astype(np.float32).reshape(len(clock), *values.shape[1:])


def rgb_frames(demo_set: DemoSet, demo: Demo, channel: Channel) -> np.ndarray:
    """An image channel as (N, H, W, 3) uint8: grayscale (N, H, W[, 1]) repeated to RGB."""
    frames = demo.obs[channel.name]
    if frames.ndim == 3:
        frames = frames[..., None]
    if frames.ndim != 4 or frames.shape[-1] not in (1, 3):
        raise CnmpError(
            f"{demo_set.path}: {demo.name}/obs/{channel.name} has frames of shape {frames.shape[1:]}, "
            "expected (H, W), (H, W, 1) or (H, W, 3) to write as video"
        )
    return np.repeat(frames, 3, axis=-1) if frames.shape[-1] == 1 else frames
