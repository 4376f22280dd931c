"""Which source names become which channels: ``--map`` parsed, default names and roles, the plan of
channels from the first demo, and each ``RawDemo`` as a ``Demo`` of those channels."""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from cnmp_cli.data.demo import ROLES, SM_ROLES, Channel, Demo, Role
from cnmp_cli.data.importers.source import RawDemo, Source, is_image
from cnmp_cli.errors import CnmpError

ChannelMapping = dict[str, tuple[str, Role | None]]

CHANNEL_NAME = re.compile(r"^[a-z0-9_]+$")
SENSOR_WORDS = ("force", "wrench", "effort", "torque", "tactile", "contact", "pressure")
MOTOR_WORDS = ("joint", "position", "pos", "state", "qpos", "eef", "gripper", "pose")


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
