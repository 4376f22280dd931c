"""What an importer's reader gets and gives: ``ReadOptions`` in, a ``Source`` of ``RawDemo`` out, keyed by
the source's own names (a topic, a column, a feature)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cnmp_cli.data.demo import Role


@dataclass(frozen=True)
class ReadOptions:
    """What the reader needs to know: which source names were asked for, and how to sample.

    ``selected`` holds the mapped and param names (None: take every supported stream); ``params`` the names
    that become gamma, which a reader must not treat as a time series (e.g. resample).
    """

    selected: frozenset[str] | None
    params: frozenset[str]
    rate_hz: float
    split_gap_s: float | None
    image_size: int


@dataclass
class RawDemo:
    """One demonstration as read, keyed by source names.

    ``t`` (N,) seconds; ``streams[name]`` (N, d) numbers or (N, H, W, C) uint8 images; ``constants[name]``
    () or (k,) numbers known for the whole demo (episode metadata); ``split`` "train"/"valid" when the
    source fixes it; ``label`` says where it came from in messages (a file, an episode, a bag segment).
    """

    label: str
    t: np.ndarray
    streams: dict[str, np.ndarray]
    constants: dict[str, Any] = field(default_factory=dict)
    scene: dict = field(default_factory=dict)
    split: str | None = None


@dataclass
class Source:
    """A source opened by an importer: ``count`` demos yielded lazily by ``demos``.

    ``word`` names a source key in messages ("column", "topic", "feature"); ``role_hints`` defaults the
    importer knows better than names (a message type, a source file's own roles); ``actions_key`` is the
    stream stored as ``Demo.actions``; ``skipped`` lists what was left out and why, ``notes`` what the
    user should know of what was kept (a gap interpolated across), for the report.
    """

    path: Path
    word: str
    count: int
    demos: Iterable[RawDemo]
    task: dict
    env_args: dict = field(default_factory=dict)
    role_hints: dict[str, Role] = field(default_factory=dict)
    actions_key: str | None = None
    skipped: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def is_image(array: np.ndarray) -> bool:
    """True for (N, H, W[, C]) uint8 arrays."""
    return array.dtype == np.uint8 and array.ndim >= 3
