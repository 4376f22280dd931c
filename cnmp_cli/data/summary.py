"""What ``cnmp inspect`` shows of a demonstration file (``DemoSet.summary``): each channel's value range,
one line per demo and the masks' sizes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnmp_cli.data.demo import Channel, Demo


@dataclass
class DemoLine:
    """One demo as ``DemoSet.summary`` describes it."""

    name: str
    mask: str
    samples: int
    t: tuple[float, float]  # first and last time, s
    params: np.ndarray | None
    action_dim: int | None


@dataclass
class DemoSummary:
    """``ranges``: (channel, smallest, largest value; None without demos) each; ``demos``; ``masks``:
    {filter key: how many demos}."""

    ranges: list[tuple[Channel, float | None, float | None]]
    demos: list[DemoLine]
    masks: dict[str, int]


def summarize(channels: list[Channel], demos: list[Demo], masks: dict[str, list[str]]) -> DemoSummary:
    """The summary of ``demos`` recorded with ``channels``; ``masks`` {filter key: demo names}. A param
    channel's range is over its slice of each demo's ``params`` (P,), any other's over ``obs`` (N, dim)."""
    params = [c for c in channels if c.role == "param"]
    ranges = []
    for c in channels:
        if not demos:
            ranges.append((c, None, None))
            continue
        if c.role == "param":  # this channel's slice of gamma
            start = sum(p.dim for p in params[: params.index(c)])
            values = np.stack([d.params[start : start + c.dim] for d in demos])
        else:
            values = np.concatenate([d.obs[c.name].reshape(d.num_samples, -1) for d in demos])
        ranges.append((c, float(values.min()), float(values.max())))
    mask_of = {n: k for k, names in masks.items() for n in names}
    lines = [
        DemoLine(
            d.name,
            mask_of.get(d.name, ""),
            d.num_samples,
            (float(d.t[0]), float(d.t[-1])),
            d.params,
            d.actions.shape[1] if d.actions is not None else None,
        )
        for d in demos
    ]
    return DemoSummary(ranges, lines, {k: len(v) for k, v in masks.items()})
