"""A ROS 2 bag folder (sqlite3 or MCAP storage) or a ROS 1 ``.bag`` file, read with ``rosbags``.

Each topic of a supported message type is one stream, at the bag's receive times:

    sensor_msgs/msg/JointState          position, one value per joint
    geometry_msgs/msg/WrenchStamped     force xyz, torque xyz (6)
    geometry_msgs/msg/PoseStamped       position xyz, orientation xyzw (7)
    std_msgs/msg/Float64MultiArray      data

The streams are resampled onto one clock at ``rate_hz`` over the span they all cover; a demo is the bag,
or each stretch between gaps (a topic silent for longer than ``split_gap_s``). A param topic is not
resampled: its value in force at the start of the demo, which must not change within it, is gamma.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from cnmp_cli.data.format import Role
from cnmp_cli.data.importers.resampling import resample
from cnmp_cli.data.importers.source import RawDemo, ReadOptions, Source
from cnmp_cli.errors import CnmpError

Stream = tuple[np.ndarray, np.ndarray]  # stamps (M,) s from the bag's start, values (M, d)


def joint_positions(msg: Any) -> list[float]:
    return list(msg.position)


def wrench(msg: Any) -> list[float]:
    f, tau = msg.wrench.force, msg.wrench.torque
    return [f.x, f.y, f.z, tau.x, tau.y, tau.z]


def pose(msg: Any) -> list[float]:
    p, q = msg.pose.position, msg.pose.orientation
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def array_data(msg: Any) -> list[float]:
    return list(msg.data)


EXTRACTORS: dict[str, tuple[Callable[[Any], list[float]], Role | None]] = {
    "sensor_msgs/msg/JointState": (joint_positions, "motor"),
    "geometry_msgs/msg/WrenchStamped": (wrench, "sensor"),
    "geometry_msgs/msg/PoseStamped": (pose, "motor"),
    "std_msgs/msg/Float64MultiArray": (array_data, None),
}


def open_rosbag(path: Path, options: ReadOptions) -> Source:
    """The supported topics of a bag, resampled, as one demo per common stretch."""
    if not (path.is_dir() or (path.is_file() and path.suffix == ".bag")):
        raise CnmpError(f"{path}: expected a ROS 2 bag folder (metadata.yaml) or a ROS 1 .bag file")
    streams, msgtypes, skipped = read_topics(path, options.selected)
    held = {name: streams.pop(name) for name in options.params if name in streams}
    if options.selected is None:
        for name in [k for k, (stamps, _) in streams.items() if len(stamps) < 2]:
            del streams[name]
            skipped.append(f"{name} (one message: too few to resample; it can be a param)")
    if not streams:
        raise CnmpError(
            f"{path}: no topic to resample; supported message types are {', '.join(EXTRACTORS)}"
            + (f" (skipped: {'; '.join(skipped)})" if skipped else "")
        )
    segments = resample(streams, options.rate_hz, options.split_gap_s)
    if not segments:
        spans = ", ".join(f"{k} {s[0][0]:.3f}-{s[0][-1]:.3f} s" for k, s in streams.items())
        hint = "; a topic published once can be a param (TOPIC=NAME:param)"
        raise CnmpError(
            f"{path}: the topics share no stretch of two samples at {options.rate_hz} Hz ({spans})"
            + (hint if any(len(stamps) < 2 for stamps, _ in streams.values()) else "")
        )
    notes = [] if options.split_gap_s is not None else silences(streams, segments, options.rate_hz)
    demos = []
    for i, (start, t, values) in enumerate(segments):
        label = str(path) if len(segments) == 1 else f"{path} segment {i} ({start:.3f}-{start + t[-1]:.3f} s)"
        constants = {
            name: held_value(label, name, stream, start, start + t[-1]) for name, stream in held.items()
        }
        demos.append(RawDemo(label, t, values, constants, scene={"bag": path.name, "start_s": start}))
    return Source(
        path=path,
        word="topic",
        count=len(demos),
        demos=demos,
        task={"name": f"rosbag:{path.stem}", "source": str(path), "rate_hz": options.rate_hz},
        role_hints={name: EXTRACTORS[t][1] for name, t in msgtypes.items() if EXTRACTORS[t][1]},
        skipped=skipped,
        notes=notes,
    )


SILENCE_PERIODS = 10  # a topic silent for this many of its median periods (and 2 resampled ones) is a gap


def silences(
    streams: dict[str, Stream], segments: list[tuple[float, np.ndarray, dict]], rate_hz: float
) -> list[str]:
    """One note per topic that falls silent within a demo, which the resampling then interpolates across
    (a take's end and the next one's start, when a bag holds several): where and for how long.
    ``segments``: ``resample``'s [(start s, t (N,) s from start, values)]."""
    notes = []
    for name, (stamps, _) in streams.items():
        steps = np.diff(stamps)
        if not len(steps):
            continue
        limit = max(SILENCE_PERIODS * float(np.median(steps)), 2.0 / rate_hz)
        inside = [  # a silence that overlaps a demo by more than the limit
            k
            for k in np.flatnonzero(steps > limit)
            if any(
                min(stamps[k + 1], start + t[-1]) - max(stamps[k], start) > limit for start, t, _ in segments
            )
        ]
        if inside:
            k = max(inside, key=lambda j: steps[j])
            notes.append(
                f"topic {name!r} has no message for {steps[k]:.2f} s from {stamps[k]:.2f} s "
                f"({len(inside)} such gap{'s' if len(inside) > 1 else ''}); the demo interpolates across "
                "it; --split-gap SECONDS starts a new demo at each"
            )
    return notes


def read_topics(
    path: Path, selected: frozenset[str] | None
) -> tuple[dict[str, Stream], dict[str, str], list[str]]:
    """{topic: (stamps (M,) s, values (M, d))}, {topic: message type}, and the topics left out and why."""
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            topics = {name: info.msgtype for name, info in reader.topics.items()}
            for name in sorted(selected or ()):
                if name not in topics:
                    known = ", ".join(sorted(topics))
                    raise CnmpError(f"{path}: no topic {name!r} (from --map or params); it has {known}")
            chosen, skipped = {}, []
            for name, msgtype in sorted(topics.items()):
                if selected is not None and name not in selected:
                    continue
                if msgtype in EXTRACTORS:
                    chosen[name] = msgtype
                elif selected is not None:
                    raise CnmpError(
                        f"{path}: topic {name!r} has message type {msgtype}, which is not supported; "
                        f"expected one of {', '.join(EXTRACTORS)}"
                    )
                else:
                    skipped.append(f"{name} ({msgtype}: unsupported message type)")
            stamps: dict[str, list[int]] = {name: [] for name in chosen}
            values: dict[str, list[list[float]]] = {name: [] for name in chosen}
            connections = [c for c in reader.connections if c.topic in chosen]
            for connection, stamp, raw in reader.messages(connections=connections) if connections else ():
                message = reader.deserialize(raw, connection.msgtype)
                stamps[connection.topic].append(stamp)
                values[connection.topic].append(EXTRACTORS[connection.msgtype][0](message))
            bag_start = reader.start_time
    except CnmpError:
        raise
    except Exception as exc:  # the readers raise many kinds (sqlite, mcap, yaml, serde, missing files)
        raise CnmpError(f"{path}: cannot be read as a ROS bag ({type(exc).__name__}: {exc})") from exc
    streams = {}
    for name in chosen:
        if not stamps[name]:
            if selected is not None:
                raise CnmpError(f"{path}: topic {name!r} has no messages")
            skipped.append(f"{name} (no messages)")
            continue
        streams[name] = as_stream(path, name, stamps[name], values[name], bag_start)
    return streams, {k: chosen[k] for k in streams}, skipped


def as_stream(
    path: Path, topic: str, stamps_ns: list[int], values: list[list[float]], start_ns: int
) -> Stream:
    """Messages as (stamps (M,) s since ``start_ns``, values (M, d)); of equal stamps the last is kept."""
    dims = {len(v) for v in values}
    if len(dims) != 1 or 0 in dims:
        first_other = next(i for i, v in enumerate(values) if len(v) != len(values[0]) or not v)
        raise CnmpError(
            f"{path}: topic {topic!r} message {first_other} has {len(values[first_other])} values, "
            f"expected {len(values[0])} like message 0 (and at least one)"
        )
    order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
    stamps = (np.asarray(stamps_ns, dtype=np.int64)[order] - start_ns) * 1e-9
    array = np.asarray(values, dtype=np.float64)[order]
    keep = np.append(np.diff(stamps) > 0, True)
    return stamps[keep], array[keep]


def held_value(label: str, topic: str, stream: Stream, start: float, end: float) -> np.ndarray:
    """The value of a param topic over [start, end] s: the last one before, else the first within; (d,)."""
    stamps, values = stream
    before = int(np.searchsorted(stamps, start, side="right")) - 1
    index = before if before >= 0 else 0
    if stamps[index] > end:
        raise CnmpError(f"{label}: param topic {topic!r} has no message before {end:.3f} s")
    inside = (stamps > start) & (stamps <= end)
    changed = np.flatnonzero(inside & np.any(values != values[index], axis=1))
    if len(changed):
        raise CnmpError(
            f"{label}: param topic {topic!r} changes at {stamps[changed[0]]:.3f} s, "
            "expected one value per demo (split the bag with split_gap_s)"
        )
    return values[index]
