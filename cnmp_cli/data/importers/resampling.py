"""Streams recorded at their own rates brought onto one clock: nearest samples, common segments cut at
gaps, linear interpolation (ROS bags; the LeRobot exporter's fixed fps)."""

from __future__ import annotations

import math

import numpy as np

from cnmp_cli.data.importers.source import is_image


def nearest_indices(times: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """For each of ``queries`` (Q,) the index of the nearest of sorted ``times`` (M,): (Q,) int."""
    if len(times) == 1:
        return np.zeros(len(queries), dtype=int)
    right = np.clip(np.searchsorted(times, queries), 1, len(times) - 1)
    left = right - 1
    return np.where(queries - times[left] <= times[right] - queries, left, right)


def live_intervals(stamps: np.ndarray, split_gap_s: float | None) -> list[tuple[float, float]]:
    """The spans (start, end) s of sorted ``stamps`` (M,) without a gap longer than ``split_gap_s``."""
    if split_gap_s is None:
        return [(float(stamps[0]), float(stamps[-1]))]
    cuts = np.flatnonzero(np.diff(stamps) > split_gap_s)
    starts = np.concatenate([[0], cuts + 1])
    ends = np.concatenate([cuts, [len(stamps) - 1]])
    return [(float(stamps[a]), float(stamps[b])) for a, b in zip(starts, ends, strict=True)]


def common_segments(
    streams: dict[str, tuple[np.ndarray, np.ndarray]], split_gap_s: float | None
) -> list[tuple[float, float]]:
    """The spans (start, end) s where every stream has data: the overlap of all, cut at gaps."""
    segments: list[tuple[float, float]] | None = None
    for stamps, _ in streams.values():
        spans = live_intervals(stamps, split_gap_s)
        if segments is None:
            segments = spans
            continue
        segments = [
            (max(a0, b0), min(a1, b1)) for a0, a1 in segments for b0, b1 in spans if max(a0, b0) < min(a1, b1)
        ]
    return segments or []


def resample(
    streams: dict[str, tuple[np.ndarray, np.ndarray]], rate_hz: float, split_gap_s: float | None
) -> list[tuple[float, np.ndarray, dict[str, np.ndarray]]]:
    """Streams at their own rates onto one clock at ``rate_hz``, one entry per common segment.

    ``streams[name]`` = (stamps (M,) s sorted, values (M, d)); returns [(start s, t (N,) from 0,
    {name: (N, d)})]: numbers interpolated linearly, uint8 images by the nearest sample.
    """
    out = []
    for start, end in common_segments(streams, split_gap_s):
        n = int(math.floor((end - start) * rate_hz + 1e-9)) + 1
        if n < 2:
            continue
        clock = start + np.arange(n) / rate_hz
        values = {}
        for name, (stamps, samples) in streams.items():
            if is_image(samples):
                values[name] = samples[nearest_indices(stamps, clock)]
            else:
                flat = samples.reshape(len(stamps), -1)
                values[name] = np.stack([np.interp(clock, stamps, col) for col in flat.T], axis=1)
        out.append((start, clock - start, values))
    return out
