"""The steps every importer shares: naming, default roles, resampling, the valid split, writing, validation.

An importer reads its source into a :class:`Source`: a sequence of :class:`RawDemo` whose ``streams`` are
keyed by the source's own names (a topic, a column, a feature). :func:`write_import` turns those into
channels (``mapping`` and ``params`` first, defaults otherwise), writes the demos through ``DemoWriter`` to
a temporary file next to ``out``, validates it with ``load_demos`` and only then renames it to ``out``.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cnmp_cli.data.format import ROLES, SM_ROLES, Channel, Demo, DemoWriter, Role, load_demos
from cnmp_cli.errors import CnmpError

ChannelMapping = dict[str, tuple[str, Role | None]]

CHANNEL_NAME = re.compile(r"^[a-z0-9_]+$")
SENSOR_WORDS = ("force", "wrench", "effort", "torque", "tactile", "contact", "pressure")
MOTOR_WORDS = ("joint", "position", "pos", "state", "qpos", "eef", "gripper", "pose")
COMMIT_EVERY_S = 30.0  # each commit copies the file; importing is not interactive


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


@dataclass
class ImportReport:
    """What an import wrote: the file, its demo count, and one (source name, channel, role, dim) row each."""

    path: Path
    num_demos: int
    num_valid: int
    rows: list[tuple[str, str, str, int]]
    skipped: list[str] = field(default_factory=list)
    num_test: int = 0
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------- naming


def parse_mapping(items: list[str]) -> ChannelMapping:
    """``["SOURCE=CHANNEL[:ROLE]", ...]`` (``--map``) as {source name: (channel, role or None)}."""
    mapping: ChannelMapping = {}
    channels: dict[str, str] = {}
    for item in items:
        source, sep, target = item.partition("=")
        channel, _, role = target.partition(":")
        source, channel, role = source.strip(), channel.strip(), role.strip()
        if not sep or not source or not channel:
            raise CnmpError(f"--map {item!r}: expected TOPIC_OR_COLUMN=CHANNEL[:ROLE]")
        if not CHANNEL_NAME.match(channel):
            raise CnmpError(f"--map {item!r}: channel {channel!r} must be lower-case letters, digits and _")
        if role and role not in ROLES:
            raise CnmpError(f"--map {item!r}: role {role!r}, expected one of {', '.join(ROLES)}")
        if source in mapping:
            raise CnmpError(f"--map {item!r}: {source!r} is mapped twice")
        if channel in channels:
            raise CnmpError(f"--map {item!r}: channel {channel!r} is already taken by {channels[channel]!r}")
        mapping[source] = (channel, role or None)  # type: ignore[assignment]
        channels[channel] = source
    return mapping


def sanitize(name: str) -> str:
    """A source name as a channel name: ``"observation.state"`` -> ``"state"``, ``"/arm/joints"`` ->
    ``"arm_joints"`` (lower case, runs of other characters become one ``_``)."""
    name = re.sub(r"^/?observations?[./]", "", name.strip())
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") or "channel"


def is_image(array: np.ndarray) -> bool:
    """True for (N, H, W[, C]) uint8 arrays."""
    return array.dtype == np.uint8 and array.ndim >= 3


def default_role(name: str, array: np.ndarray, hint: Role | None = None) -> Role:
    """Images by their array, then the importer's hint, then words in the name: force/wrench/effort ->
    sensor, joint/position/state -> motor, anything else -> sensor."""
    if is_image(array):
        return "image"
    if hint is not None:
        return hint
    lowered = name.lower()
    if any(w in lowered for w in SENSOR_WORDS):
        return "sensor"
    return "motor" if any(w in lowered for w in MOTOR_WORDS) else "sensor"


def check_known(source: Source, names: Iterable[str], available: Iterable[str], flag: str) -> None:
    """Raise naming the first of ``names`` that the source does not have."""
    available = sorted(available)
    for name in names:
        if name not in available:
            raise CnmpError(
                f"{source.path}: no {source.word} {name!r} (from {flag}); it has {', '.join(available)}"
            )


# ---------------------------------------------------------------------------------------------- plan


@dataclass(frozen=True)
class PlannedChannel:
    """Where a channel comes from: a stream sampled over time, or a constant (a param)."""

    source: str
    channel: Channel
    constant: bool


def plan_channels(
    source: Source, first: RawDemo, mapping: ChannelMapping | None, params: list[str]
) -> list[PlannedChannel]:
    """The output channels, from the first demo's streams and constants.

    With ``mapping`` only the mapped names become channels; without, every stream but the actions does.
    ``params`` (and names mapped with role "param") become "param" channels in that order, after the others.
    """
    mapping = mapping or {}
    available = set(first.streams) | set(first.constants)
    check_known(source, mapping, available, "--map")
    check_known(source, params, available, "params")
    param_names = list(params) + [
        k for k, (_, role) in mapping.items() if role == "param" and k not in params
    ]
    if not mapping:
        param_names += [k for k in first.constants if source.role_hints.get(k) == "param" and k not in params]
    stream_names = (
        [k for k in mapping if k not in param_names]
        if mapping
        else [k for k in first.streams if k != source.actions_key and k not in param_names]
    )
    plan = []
    for name in stream_names:
        if name not in first.streams:
            raise CnmpError(
                f"{source.path}: {source.word} {name!r} is constant per demo, map it with role param"
            )
        array = first.streams[name]
        channel_name, role = mapping.get(name, (sanitize(name), None))
        role = role or default_role(name, array, source.role_hints.get(name))
        if role == "image" and not is_image(array):
            raise CnmpError(
                f"{source.path}: {source.word} {name!r} is {array.dtype} {array.shape[1:]}, "
                "expected (H, W[, C]) uint8 frames for role image"
            )
        if role != "image" and is_image(array):
            raise CnmpError(
                f"{source.path}: {source.word} {name!r} holds images, expected role image, not {role}"
            )
        shape = tuple(array.shape[1:]) if role == "image" else None
        plan.append(
            PlannedChannel(name, Channel(channel_name, int(np.prod(array.shape[1:])), role, shape), False)
        )
    for name in param_names:
        value = constant_value(first, name, source.word)
        channel_name = mapping.get(name, (sanitize(name), None))[0]
        plan.append(PlannedChannel(name, Channel(channel_name, value.size, "param"), True))
    taken: dict[str, str] = {}
    for p in plan:
        if p.channel.name in taken:
            raise CnmpError(
                f"{source.path}: {source.word}s {taken[p.channel.name]!r} and {p.source!r} both become "
                f"channel {p.channel.name!r}; rename one with --map {p.source}=NAME"
            )
        taken[p.channel.name] = p.source
    if not any(p.channel.role in SM_ROLES for p in plan):
        raise CnmpError(
            f"{source.path}: no motor or sensor channel among {', '.join(sorted(available))}; "
            "map one with --map NAME=CHANNEL:motor"
        )
    return plan


def constant_value(raw: RawDemo, name: str, word: str) -> np.ndarray:
    """The value of ``name`` for the whole demo, (k,) float32: a constant, or a stream that never changes."""
    if name in raw.constants:
        value = raw.constants[name]
    else:
        stream = raw.streams[name].reshape(len(raw.t), -1)
        changed = np.flatnonzero(np.any(stream != stream[0], axis=1))
        if len(changed):
            raise CnmpError(
                f"{raw.label}: {word} {name!r} changes at sample {int(changed[0])}, "
                "expected a value constant over the demo to use as a param"
            )
        value = stream[0]
    try:
        array = np.asarray(value, dtype=np.float32).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise CnmpError(
            f"{raw.label}: {word} {name!r} is {value!r}, expected numbers to use as a param"
        ) from exc
    if array.size == 0 or not np.all(np.isfinite(array)):
        raise CnmpError(f"{raw.label}: {word} {name!r} is {value!r}, expected finite numbers for a param")
    return array


def to_demo(raw: RawDemo, first: RawDemo, plan: list[PlannedChannel], source: Source) -> Demo:
    """One ``Demo`` for ``plan``, checking that ``raw`` has the same streams as the first demo."""
    if set(raw.streams) != set(first.streams):
        missing = sorted(set(first.streams) - set(raw.streams))
        extra = sorted(set(raw.streams) - set(first.streams))
        raise CnmpError(
            f"{raw.label}: {source.word}s differ from {first.label}: missing {missing or 'none'}, "
            f"extra {extra or 'none'}; expected the same {source.word}s in every demo"
        )
    n = len(raw.t)
    obs, params = {}, []
    for p in plan:
        if p.constant:
            value = constant_value(raw, p.source, source.word)
            if value.size != p.channel.dim:
                raise CnmpError(
                    f"{raw.label}: {source.word} {p.source!r} has {value.size} values, "
                    f"expected {p.channel.dim} like {first.label}"
                )
            params.append(value)
            continue
        array = raw.streams[p.source]
        if array.shape[1:] != first.streams[p.source].shape[1:]:
            raise CnmpError(
                f"{raw.label}: {source.word} {p.source!r} has shape {array.shape[1:]}, "
                f"expected {first.streams[p.source].shape[1:]} like {first.label}"
            )
        if len(array) != n:
            raise CnmpError(
                f"{raw.label}: {source.word} {p.source!r} has {len(array)} samples, expected {n} like t"
            )
        if p.channel.role != "image":
            array = array.reshape(n, -1)
            finite = np.isfinite(array)
            if not finite.all():
                row = int(np.flatnonzero(~finite.all(axis=1))[0])
                raise CnmpError(f"{raw.label}: {source.word} {p.source!r} is NaN or Inf at sample {row}")
            array = array.astype(np.float32)
        obs[p.channel.name] = array
    actions = None
    if source.actions_key is not None and source.actions_key in raw.streams:
        actions = np.asarray(raw.streams[source.actions_key], dtype=np.float32).reshape(n, -1)
    scene = {"source": raw.label, **raw.scene}
    return Demo(
        "",
        np.asarray(raw.t, dtype=np.float64),
        obs,
        np.concatenate(params) if params else None,
        actions,
        scene,
    )


# ---------------------------------------------------------------------------------------------- time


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


# ---------------------------------------------------------------------------------------------- split, write


def assign_splits(count: int, valid_fraction: float, seed: int, test_fraction: float = 0.0) -> list[str]:
    """The split of each demo: a seeded ``valid_fraction`` "valid" (at least one of two or more), then a
    seeded ``test_fraction`` "test" of the others (at least one when above 0, and one demo left to train
    on), the rest "train". The valid demos do not depend on ``test_fraction``."""
    n_valid = min(max(round(valid_fraction * count), 1), count - 1) if count >= 2 else 0
    valid = set(np.random.default_rng(seed).choice(count, size=n_valid, replace=False).tolist())
    rest = [i for i in range(count) if i not in valid]
    n_test = min(max(round(test_fraction * count), 1), len(rest) - 1) if test_fraction > 0 else 0
    if test_fraction > 0 and n_test < 1:
        raise CnmpError(
            f"test_fraction {test_fraction}: {count} demos leave none to test on besides training"
        )
    test = set(np.random.default_rng([seed, 1]).choice(rest, size=n_test, replace=False).tolist())
    return ["valid" if i in valid else "test" if i in test else "train" for i in range(count)]


def temporary_path(out: Path) -> Path:
    """Where an import writes before the rename: next to ``out``, on the same file system."""
    return out.with_name(out.name + ".importing")


def remove_leftovers(tmp: Path) -> None:
    """Remove the temporary file and the writer's own commit file."""
    for path in (tmp, tmp.with_name(tmp.name + ".tmp")):
        path.unlink(missing_ok=True)


def write_import(
    open_source: Callable[[ReadOptions], Source],
    out: str | os.PathLike,
    *,
    mapping: ChannelMapping | None,
    params: list[str] | None,
    rate_hz: float,
    split_gap_s: float | None,
    image_size: int,
    valid_fraction: float,
    seed: int,
    test_fraction: float = 0.0,
) -> ImportReport:
    """Read a source, write it to ``out`` and validate it; on any error no ``out`` (nor temporary) is left."""
    out = Path(out)
    if out.exists():
        raise CnmpError(f"{out}: exists already; choose another --out or delete it to import afresh")
    if not rate_hz > 0:
        raise CnmpError(f"--rate {rate_hz:g}: expected a positive number of samples per second")
    if split_gap_s is not None and not split_gap_s > 0:
        raise CnmpError(f"--split-gap {split_gap_s:g}: expected a positive number of seconds")
    if not 0.0 <= valid_fraction < 1.0:
        raise CnmpError(f"valid_fraction {valid_fraction}: expected a number in [0, 1)")
    if not 0.0 <= test_fraction < 1.0 or valid_fraction + test_fraction >= 1.0:
        raise CnmpError(
            f"test_fraction {test_fraction}: expected a number in [0, 1) that leaves demos to train on "
            f"beside valid_fraction {valid_fraction}"
        )
    if image_size < 1:
        raise CnmpError(f"image_size {image_size}: expected a positive number of pixels")
    params = list(params or [])
    param_names = set(params) | {k for k, (_, role) in (mapping or {}).items() if role == "param"}
    selected = frozenset(set(mapping) | param_names) if mapping else None
    options = ReadOptions(selected, frozenset(param_names), rate_hz, split_gap_s, image_size)
    source = open_source(options)
    if source.count == 0:
        raise CnmpError(f"{source.path}: holds no demonstrations")
    tmp = temporary_path(out)
    remove_leftovers(tmp)
    try:
        return _write(source, out, tmp, mapping, params, valid_fraction, seed, test_fraction)
    except BaseException:
        remove_leftovers(tmp)
        raise


def _write(
    source: Source,
    out: Path,
    tmp: Path,
    mapping: ChannelMapping | None,
    params: list[str],
    valid_fraction: float,
    seed: int,
    test_fraction: float,
) -> ImportReport:
    demos: Iterator[RawDemo] = iter(source.demos)
    first = next(demos)
    plan = plan_channels(source, first, mapping, params)
    channels = [p.channel for p in plan]
    made = assign_splits(source.count, valid_fraction, seed, test_fraction)
    count = num_valid = num_test = 0
    writer = DemoWriter(tmp, channels, source.task, source.env_args, commit_every_s=COMMIT_EVERY_S)
    try:
        for raw in itertools.chain([first], demos):
            split = raw.split or made[count]
            writer.append(to_demo(raw, first, plan, source), split)
            count += 1
            num_valid += split == "valid"
            num_test += split == "test"
    except BaseException:
        writer.abort()  # nothing more is committed; the caller removes the temporary file
        raise
    writer.close()
    load_demos(tmp)  # the reader's own validation, before the file is given its name
    os.replace(tmp, out)
    rows = [(p.source, p.channel.name, p.channel.role, p.channel.dim) for p in plan]
    if source.actions_key is not None and first.streams.get(source.actions_key) is not None:
        actions = first.streams[source.actions_key]
        rows.append((source.actions_key, "actions", "actions", int(np.prod(actions.shape[1:]))))
    return ImportReport(out, count, num_valid, rows, list(source.skipped), num_test, list(source.notes))
