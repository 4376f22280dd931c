"""The demonstration file: HDF5 laid out like robomimic, validated when read.

Layout (``format = "cnmp-demos"``)::

    /data                 attrs: total, format, format_version, channels (JSON), task (JSON), env_args (JSON)
    /data/demo_<i>        attrs: num_samples, scene (JSON: what the demo was drawn in, e.g. a room)
        t                 (N,) float64, seconds, strictly increasing
        obs/<channel>     (N, dim) float32; image channels (N, H, W[, C]) uint8
        params            (P,) float32, task parameters gamma (channels with role "param", in order)
        actions           (N, A) float32, what a controller commanded (optional)
    /mask/train, /mask/valid, /mask/test   demo names as bytes (robomimic filter keys; test: never
                                           trained or validated on)

A plain robomimic file (no ``channels``, no ``t``) is read too: channels are inferred from ``obs/`` and
t is the sample index.
"""

from __future__ import annotations

import json
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import h5py
import numpy as np

from cnmp_cli.data.files import check_name, lock, release, try_lock
from cnmp_cli.data.journal import JournaledFile, journal_path, recover, sync_dir
from cnmp_cli.errors import CnmpError

FORMAT_NAME = "cnmp-demos"
FORMAT_VERSION = 1
Role = Literal["motor", "sensor", "image", "param"]
ROLES = ("motor", "sensor", "image", "param")
SM_ROLES = ("motor", "sensor")


@dataclass(frozen=True)
class Channel:
    """One named block of a demonstration: ``dim`` values per sample (images: ``shape`` = (H, W[, C]))."""

    name: str
    dim: int
    role: Role
    shape: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        check_name(self.name, "channel")  # it names obs/<channel>, a column, a video's folder

    def to_json(self) -> dict:
        out = {"name": self.name, "dim": self.dim, "role": self.role}
        if self.shape is not None:
            out["shape"] = list(self.shape)
        return out

    @staticmethod
    def from_json(item: dict, where: str) -> Channel:
        try:
            name, dim, role = item["name"], item["dim"], str(item["role"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CnmpError(f"{where}: each channel needs name, dim and role, got {item!r}") from exc
        if type(dim) is not int:
            raise CnmpError(f"{where}: channel {name!r} has dim {dim!r}, expected a whole number >= 1")
        check_name(name, f"{where}: channel")
        if role not in ROLES:
            raise CnmpError(
                f"{where}: channel {name!r} has role {role!r}, expected one of {', '.join(ROLES)}"
            )
        if dim < 1:
            raise CnmpError(f"{where}: channel {name!r} has dim {dim}, expected >= 1")
        shape = item.get("shape")
        if shape is not None:
            whole = isinstance(shape, list) and all(type(s) is int for s in shape)
            shape = tuple(shape) if whole else ()
            if not shape or min(shape) < 1 or int(np.prod(shape)) != dim:
                raise CnmpError(
                    f"{where}: channel {name!r} has shape {item['shape']!r}, expected a list of sizes "
                    f"whose product is its dim {dim}"
                )
        return Channel(name, dim, role, shape or None)  # type: ignore[arg-type]


def offsets(channels: list[Channel]) -> np.ndarray:
    """Where each channel starts in the concatenated SM vector: (n_channels + 1,), the last is the total."""
    return np.cumsum([0] + [c.dim for c in channels])


@dataclass
class Demo:
    """One demonstration.

    ``t`` (N,) seconds; ``obs[name]`` (N, dim) float32 or (N, H, W[, C]) uint8; ``params`` (P,);
    ``actions`` (N, A); ``scene`` the scene it was drawn in (JSON-able: a room, a setting, a container).
    """

    name: str
    t: np.ndarray
    obs: dict[str, np.ndarray]
    params: np.ndarray | None = None
    actions: np.ndarray | None = None
    scene: dict = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return len(self.t)

    def index_at(self, fraction: float) -> int:
        """The sample nearest to ``fraction`` in [0, 1] of the demo's length (float64, half to even)."""
        return sample_index(fraction, self.num_samples)

    def phase(self) -> np.ndarray:
        """Time scaled to [0, 1] (the thesis's time invariance), (N,)."""
        return (self.t - self.t[0]) / (self.t[-1] - self.t[0])

    def sm(self, channels: list[Channel]) -> np.ndarray:
        """The sensorimotor values of ``channels`` side by side, (N, sum of dims) float32."""
        return np.concatenate([self.obs[c.name].reshape(self.num_samples, -1) for c in channels], axis=1)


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


@dataclass
class DemoSet:
    """The demonstrations of one file, with their channels, masks and provenance."""

    path: Path
    channels: list[Channel]
    demos: list[Demo]
    masks: dict[str, list[str]] = field(default_factory=dict)
    task: dict = field(default_factory=dict)
    env_args: dict = field(default_factory=dict)

    def recorded_as(self, channels: list[Channel], task: dict) -> bool:
        """Whether the file was recorded with these channels and task settings (a recording resumes it)."""
        return [c.to_json() for c in self.channels] == [c.to_json() for c in channels] and self.task == task

    def by_role(self, *roles: str) -> list[Channel]:
        return [c for c in self.channels if c.role in roles]

    @property
    def sm_channels(self) -> list[Channel]:
        """Channels the CNMP predicts and can be conditioned on (motor and sensor)."""
        return self.by_role(*SM_ROLES)

    def demo(self, name: str) -> Demo:
        """The demo called ``name``."""
        for d in self.demos:
            if d.name == name:
                return d
        example = self.demos[0].name if self.demos else "none: the file holds no demos"
        raise CnmpError(f"{self.path}: no demo {name!r}, expected e.g. {example}")

    def summary(self) -> DemoSummary:
        """What ``cnmp inspect`` shows: each channel's range over the demos, each demo's mask, length,
        times, parameters and action width, and the masks' sizes."""
        params = self.by_role("param")
        ranges = []
        for c in self.channels:
            if not self.demos:
                ranges.append((c, None, None))
                continue
            if c.role == "param":  # this channel's slice of gamma
                start = sum(p.dim for p in params[: params.index(c)])
                values = np.stack([d.params[start : start + c.dim] for d in self.demos])
            else:
                values = np.concatenate([d.obs[c.name].reshape(d.num_samples, -1) for d in self.demos])
            ranges.append((c, float(values.min()), float(values.max())))
        mask_of = {n: k for k, names in self.masks.items() for n in names}
        demos = [
            DemoLine(
                d.name,
                mask_of.get(d.name, ""),
                d.num_samples,
                (float(d.t[0]), float(d.t[-1])),
                d.params,
                d.actions.shape[1] if d.actions is not None else None,
            )
            for d in self.demos
        ]
        return DemoSummary(ranges, demos, {k: len(v) for k, v in self.masks.items()})

    def split(self, key: str) -> list[Demo]:
        """The demos of filter key ``key`` (all demos when the file has no such mask)."""
        if key not in self.masks:
            return list(self.demos)
        names = set(self.masks[key])
        return [d for d in self.demos if d.name in names]


def sample_index(fraction: float, length: int) -> int:
    """The sample nearest to ``fraction`` in [0, 1] of ``length`` samples: what val_mae and ``cnmp predict
    --split`` condition on."""
    return round(float(fraction) * (length - 1))


def _demo_sort_key(name: str) -> tuple[int, str]:
    tail = name.rsplit("_", 1)[-1]
    return (int(tail), name) if tail.isdigit() else (1 << 30, name)


def _json_attr(group: h5py.Group, key: str, path: Path, default):
    if key not in group.attrs:
        return default
    raw = group.attrs[key]
    try:
        return json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except json.JSONDecodeError as exc:
        raise CnmpError(f"{path}: {group.name} attr {key!r} is not valid JSON ({exc.msg})") from exc
    except (UnicodeDecodeError, RecursionError):
        raise CnmpError(f"{path}: {group.name} attr {key!r} is not JSON text") from None


def _infer_role(name: str, array: h5py.Dataset) -> Role:
    if array.dtype == np.uint8 and array.ndim >= 3:
        return "image"
    motor_words = ("joint", "eef", "gripper", "qpos", "pos")
    return "motor" if any(w in name for w in motor_words) else "sensor"


def _infer_channels(path: Path, data: h5py.Group, demo_names: list[str]) -> list[Channel]:
    """Channels of a plain robomimic file, from the first demo's ``obs/`` group."""
    obs = _group(data[demo_names[0]], "obs", f"{path}: {demo_names[0]}", "obs/<channel> datasets")
    channels = []
    for name in obs:
        ds = _dataset(obs, name, f"{path}: {demo_names[0]}/obs", "(N, dim) values")
        role = _infer_role(name, ds)
        shape = tuple(ds.shape[1:]) if role == "image" else None
        check_name(name, f"{path}: {demo_names[0]}/obs: channel")
        channels.append(Channel(name, int(np.prod(ds.shape[1:], dtype=int)), role, shape))
    return channels


def _member(parent: h5py.Group, key: str, where: str, expected: str, group: bool):
    """``parent[key]`` as a group (or a dataset), or one error line saying what it should hold."""
    item = parent.get(key)
    word, other = ("group", "dataset") if group else ("dataset", "group")
    if item is None:
        raise CnmpError(f"{where}: missing {word} {key}, expected {expected}")
    if not isinstance(item, h5py.Group if group else h5py.Dataset):
        raise CnmpError(f"{where}/{key}: is a {other}, expected a {word} of {expected}")
    return item


def _group(parent: h5py.Group, key: str, where: str, expected: str) -> h5py.Group:
    return _member(parent, key, where, expected, group=True)


def _dataset(parent: h5py.Group, key: str, where: str, expected: str) -> h5py.Dataset:
    """``parent[key]`` as a dataset of numbers, or one error line saying what it should hold."""
    item = _member(parent, key, where, expected, group=False)
    if item.dtype.kind not in "fiub" or item.shape is None:
        raise CnmpError(f"{where}/{key}: holds {item.dtype} values, expected numbers: {expected}")
    return item


def _read(ds: h5py.Dataset, where: str, dtype=None) -> np.ndarray:
    """The whole of ``ds`` (its shape checked by the caller first), or one error line."""
    try:
        return np.asarray(ds[()], dtype=dtype)
    except MemoryError:
        raise CnmpError(f"{where}: {ds.shape} values do not fit in memory") from None
    except (OSError, ValueError, TypeError) as exc:
        raise CnmpError(f"{where}: cannot be read ({str(exc).splitlines()[0]})") from exc


def _int_attr(group: h5py.HLObject, key: str, where: str, default: int) -> int:
    """The integer attribute ``key`` of ``group`` (``default`` when absent), or one error line."""
    if key not in group.attrs:
        return default
    value = np.asarray(group.attrs[key])
    number = value.shape == () and value.dtype.kind in "iuf" and np.isfinite(value)
    if not (number and value == np.floor(value)):
        raise CnmpError(f"{where}: attr {key!r} is {group.attrs[key]!r}, expected a whole number")
    return int(value)


def _check_samples(ds: h5py.Dataset, n: int, where: str) -> None:
    if not ds.shape or ds.shape[0] != n:
        raise CnmpError(f"{where}: {ds.shape[0] if ds.shape else 0} samples, expected {n} like t (ragged)")


def _read_demo(path: Path, name: str, group: h5py.Group, channels: list[Channel], explicit_t: bool) -> Demo:
    where = f"{path}: {name}"
    obs_group = _group(group, "obs", where, "obs/<channel> datasets")
    n = _int_attr(group, "num_samples", where, -1)
    if explicit_t:
        t_data = _dataset(group, "t", where, "(N,) times in seconds")
        if t_data.ndim != 1 or (n >= 0 and t_data.shape[0] != n):
            raise CnmpError(f"{where}/t: shape {t_data.shape}, expected ({max(n, 0) or 'N'},) times")
        t = _read(t_data, f"{where}/t", np.float64)
    else:
        first = next(iter(obs_group.values()), None)
        length = n if n >= 0 else len(first) if isinstance(first, h5py.Dataset) and first.shape else 0
        t = np.arange(length, dtype=np.float64)
    if n < 0:
        n = len(t)
    if len(t) != n:
        raise CnmpError(f"{where}/t: {len(t)} samples but num_samples is {n}")
    if n < 2:
        raise CnmpError(f"{where}: {n} samples, expected at least 2")
    if not np.all(np.isfinite(t)):
        raise CnmpError(f"{where}/t: contains NaN or Inf at sample {int(np.argmin(np.isfinite(t)))}")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if len(bad):
        raise CnmpError(f"{where}/t: not strictly increasing at sample {int(bad[0]) + 1}")
    obs = {}
    for ch in channels:
        if ch.role == "param":
            continue
        if ch.name not in obs_group:
            raise CnmpError(f"{where}: missing channel obs/{ch.name}")
        ds = _dataset(obs_group, ch.name, f"{where}/obs", f"({n}, {ch.dim}) values of channel {ch.name}")
        at = f"{where}/obs/{ch.name}"
        _check_samples(ds, n, at)
        if ch.role == "image":
            if ch.shape is not None and tuple(ds.shape[1:]) != tuple(ch.shape):
                raise CnmpError(f"{at}: image shape {ds.shape[1:]}, channels say {ch.shape}")
            if ds.dtype != np.uint8 or len(ds.shape) not in (3, 4):
                raise CnmpError(f"{at}: {ds.dtype} of shape {ds.shape}, expected (N, H, W[, C]) uint8 images")
            array = _read(ds, at)
        else:
            dim = int(np.prod(ds.shape[1:], dtype=np.int64))
            if dim != ch.dim:  # checked before anything is read: a declared shape may be huge
                raise CnmpError(f"{at}: dim {dim}, channels say {ch.dim}")
            array = _read(ds, at, np.float32).reshape(n, ch.dim)
            finite = np.isfinite(array)
            if not finite.all():
                row = int(np.flatnonzero(~finite.all(axis=1))[0])
                raise CnmpError(f"{at}: contains NaN or Inf at sample {row}")
        obs[ch.name] = array
    params = None
    param_dim = sum(c.dim for c in channels if c.role == "param")
    if param_dim:
        ds = _dataset(group, "params", where, f"({param_dim},) task parameters")
        if ds.size != param_dim:
            raise CnmpError(f"{where}/params: {ds.size} values, channels say {param_dim}")
        params = _read(ds, f"{where}/params", np.float32).reshape(-1)
        if not np.all(np.isfinite(params)):
            raise CnmpError(f"{where}/params: contains NaN or Inf")
    actions = None
    if "actions" in group:
        ds = _dataset(group, "actions", where, f"({n}, A) commanded actions")
        _check_samples(ds, n, f"{where}/actions")
        actions = _read(ds, f"{where}/actions", np.float32)
        if not np.all(np.isfinite(actions)):
            raise CnmpError(f"{where}/actions: contains NaN or Inf")
    scene = _json_attr(group, "scene", path, {})
    if not isinstance(scene, dict):
        raise CnmpError(f"{where}: attr 'scene' is {scene!r}, expected a JSON object")
    return Demo(name, t, obs, params, actions, scene)


@contextmanager
def _committed(path: Path, wait_s: float = 30.0):
    """``path`` opened for reading as of its last commit: a crash's journal is rolled back first, and a
    commit in progress (the writer holds the file for milliseconds) is waited for."""
    deadline = time.monotonic() + wait_s
    while True:
        if journal_path(path).exists():
            held = try_lock(path, "cnmp (rolling back a cut-short commit)")
            if held is None:  # a live writer is committing: wait for its journal to go
                if time.monotonic() > deadline:
                    raise CnmpError(f"{path}: a writer has been committing for {wait_s:g} s; try again")
                time.sleep(0.02)
                continue
            try:
                recover(path)
            finally:
                release(held)
        try:
            handle = h5py.File(path, "r")
            break
        except OSError as exc:
            busy = journal_path(path).exists() or "unable to lock file" in str(exc)
            if not busy or time.monotonic() > deadline:
                raise CnmpError(f"{path}: not a readable HDF5 file ({exc})") from exc
            time.sleep(0.02)
    with handle as f:
        yield f


def require_file(path: str | os.PathLike) -> Path:
    """``path``, or the one error line a missing demonstration file gives."""
    path = Path(path)
    if not path.exists():
        raise CnmpError(
            f"{path}: no such file, expected an HDF5 demonstration file (make one with cnmp record)"
        )
    if path.is_dir():
        raise CnmpError(f"{path}: is a folder, expected an HDF5 demonstration file")
    if not path.is_file():  # a FIFO would block the reader forever
        raise CnmpError(f"{path}: not a regular file (a FIFO, socket or device), expected an HDF5 file")
    return path


def load_demos(path: str | os.PathLike) -> DemoSet:
    """Read and validate a demonstration file (this tool's format or plain robomimic).

    Raises ``CnmpError`` naming the file, the demo and the channel on anything malformed.
    """
    path = require_file(path)
    with _committed(path) as f:
        if "data" not in f:
            raise CnmpError(f"{path}: missing group /data, expected /data/demo_<i> groups")
        data = _group(f, "data", str(path), "/data/demo_<i> groups")
        version = _int_attr(data, "format_version", f"{path}: /data", FORMAT_VERSION)
        if version < 1:
            raise CnmpError(f"{path}: format_version {version}, expected a version >= 1")
        if version > FORMAT_VERSION:
            raise CnmpError(
                f"{path}: written by a newer cnmp (format_version {version}); this cnmp reads format_version "
                f"{FORMAT_VERSION} and older: upgrade cnmp to read it"
            )
        demo_names = sorted((k for k in data if isinstance(data.get(k), h5py.Group)), key=_demo_sort_key)
        explicit = "channels" in data.attrs
        if not demo_names and not explicit:
            raise CnmpError(f"{path}: /data holds no demo_<i> groups")
        if explicit:
            raw = _json_attr(data, "channels", path, [])
            if not isinstance(raw, list) or not raw:
                raise CnmpError(f"{path}: /data attr 'channels' must be a non-empty JSON list")
            channels = [Channel.from_json(item, f"{path}: /data attr channels") for item in raw]
        else:
            channels = _infer_channels(path, data, demo_names)
        if len({c.name for c in channels}) != len(channels):
            raise CnmpError(f"{path}: /data attr channels names a channel twice")
        if not any(c.role in SM_ROLES for c in channels):
            raise CnmpError(f"{path}: no motor or sensor channel, expected at least one to predict")
        task, env_args = (_json_attr(data, key, path, {}) for key in ("task", "env_args"))
        for key, value in (("task", task), ("env_args", env_args)):
            if not isinstance(value, dict):
                raise CnmpError(f"{path}: /data attr {key!r} is {value!r}, expected a JSON object")
        if "name" in task:
            check_name(task["name"], f"{path}: /data attr task: name")  # runs/<task>/ is named after it
        demos = [_read_demo(path, name, data[name], channels, explicit) for name in demo_names]
        return DemoSet(path, channels, demos, _read_masks(path, f, set(demo_names)), task, env_args)


def _read_masks(path: Path, f: h5py.File, known: set[str]) -> dict[str, list[str]]:
    """The filter keys under ``/mask``: {key: demo names}, each name checked against ``known``."""
    if "mask" not in f:
        return {}
    masks = {}
    for key in _group(f, "mask", str(path), "filter keys (datasets of demo names)"):
        ds = f["mask"].get(key)
        if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "SOU" or ds.ndim != 1:
            raise CnmpError(f"{path}: /mask/{key} is not a list of demo names, expected (n,) strings")
        where = f"{path}: /mask/{key}"
        try:
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in _read(ds, where)]
        except UnicodeDecodeError:
            raise CnmpError(f"{where} holds a name that is not text, expected demo names") from None
        missing = [n for n in names if n not in known]
        if missing:
            raise CnmpError(f"{path}: /mask/{key} names {missing[0]}, which is not in /data")
        masks[key] = names
    for a, b in (("train", "valid"), ("train", "test"), ("valid", "test")):
        both = sorted(set(masks.get(a, [])) & set(masks.get(b, [])), key=_demo_sort_key)
        if both:
            raise CnmpError(f"{path}: {both[0]} is in /mask/{a} and in /mask/{b}, expected one of them")
    return masks


class DemoWriter:
    """Appends demos to a file so that an interruption never leaves a half-written demo.

    One writer per file: an exclusive lock on ``<file>.lock`` is held from opening to ``close``, and a
    second writer gets one clear error naming the holder. Demos are buffered and committed at most every
    ``commit_every_s`` seconds, in place and all or nothing (``cnmp_cli.data.journal``: a commit writes
    what it adds, not the file, so size and time grow linearly); the masks are resizable datasets appended
    to once per commit. A killed process leaves the last committed file, complete demos only (its journal
    is rolled back by the next reader or writer). Opening an existing file with the same channels and task
    resumes it (``count`` tells how many demos it holds). The file is first written with its first demo,
    so a recording that fails before one leaves nothing.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        channels: list[Channel],
        task: dict,
        env_args: dict | None = None,
        commit_every_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.channels = channels
        self.task = task
        self.env_args = env_args or {}
        self.commit_every_s = commit_every_s
        self._pending: list[tuple[Demo, str]] = []
        self._last_commit = time.monotonic()
        self._batch = FIRST_COMMIT_DEMOS  # demos per commit at most, adapted to the write speed
        self.count = 0
        self._lock = lock(self.path)
        try:
            recover(self.path)
            if self.path.exists():
                existing = load_demos(self.path)
                if not existing.recorded_as(channels, task):
                    raise CnmpError(
                        f"{self.path}: exists with other channels or task settings; "
                        "choose another --out or delete it to record afresh"
                    )
                self.count = len(existing.demos)
        except BaseException:
            self._unlock()
            raise

    def append(self, demo: Demo, split: str = "train") -> None:
        """Queue one demo (named ``demo_<count>``) for the filter key ``split``. A commit comes every
        ``commit_every_s`` seconds, or sooner once the queue holds what takes about ``COMMIT_WRITE_S`` to
        write (measured at each commit), so that a fast generator's commits stay short and frequent."""
        demo.name = f"demo_{self.count + len(self._pending)}"
        self._pending.append((demo, split))
        if len(self._pending) >= self._batch or time.monotonic() - self._last_commit >= self.commit_every_s:
            self._commit()

    def close(self) -> None:
        try:
            if self._pending:
                self._commit()
        finally:
            self._unlock()

    def abort(self) -> None:
        """Stop without committing what is pending (the file keeps its committed demos)."""
        self._pending.clear()
        self._unlock()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _unlock(self) -> None:
        if self._lock is not None:
            release(self._lock)
            self._lock = None

    def _commit(self) -> None:
        started = time.monotonic()
        if self.path.exists():  # in place, all or nothing: the journal rolls a cut-short commit back
            with JournaledFile(self.path) as raw:
                with h5py.File(raw, "a", libver=LIBVER) as f:
                    self._write_pending(f)
                raw.commit()
        else:  # the first commit makes the file whole, then renames it into place
            tmp = self.path.with_name(self.path.name + ".tmp")
            with h5py.File(tmp, "w", libver=LIBVER, fs_strategy="fsm", fs_persist=True) as f:
                self._write_pending(f)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
            sync_dir(self.path)
        self.count += len(self._pending)
        per_demo = (time.monotonic() - started) / max(1, len(self._pending))
        self._batch = max(1, int(COMMIT_WRITE_S / max(per_demo, 1e-6)))
        self._pending.clear()
        self._last_commit = time.monotonic()

    def _write_pending(self, f: h5py.File) -> None:
        data = f.require_group("data")
        if "format" not in data.attrs:
            data.attrs["format"] = FORMAT_NAME
            data.attrs["format_version"] = FORMAT_VERSION
            data.attrs["channels"] = json.dumps([c.to_json() for c in self.channels])
            data.attrs["task"] = json.dumps(self.task)
            data.attrs["env_args"] = json.dumps(self.env_args)
        added: dict[str, list[bytes]] = {"train": [], "valid": []}
        for demo, split in self._pending:
            self._write_demo(data, demo)
            added.setdefault(split, []).append(demo.name.encode())
        masks = f.require_group("mask")
        for split, names in added.items():
            _append_mask(masks, split, names)
        data.attrs["total"] = int(data.attrs.get("total", 0)) + sum(d.num_samples for d, _ in self._pending)

    def _write_demo(self, data: h5py.Group, demo: Demo) -> None:
        group = data.create_group(demo.name)
        group.attrs["num_samples"] = demo.num_samples
        if demo.scene:
            group.attrs["scene"] = json.dumps(demo.scene)
        group.create_dataset("t", data=np.asarray(demo.t, dtype=np.float64))
        obs = group.create_group("obs")
        for ch in self.channels:
            if ch.role == "param":
                continue
            array = demo.obs[ch.name]
            if ch.role == "image":
                obs.create_dataset(
                    ch.name,
                    data=np.asarray(array, dtype=np.uint8),
                    compression="gzip",
                    chunks=(min(len(array), 64), *array.shape[1:]),
                )
            else:
                obs.create_dataset(
                    ch.name, data=np.asarray(array, dtype=np.float32).reshape(len(demo.t), ch.dim)
                )
        if demo.params is not None:
            group.create_dataset("params", data=np.asarray(demo.params, dtype=np.float32))
        if demo.actions is not None:
            group.create_dataset("actions", data=np.asarray(demo.actions, dtype=np.float32))


FIRST_COMMIT_DEMOS = 64
COMMIT_WRITE_S = 0.25  # a commit writes about this long at most
MASK_NAME = np.dtype("S32")
LIBVER = ("v110", "latest")  # compact object headers (a small demo's overhead drops by a third); HDF5 >= 1.10


def _append_mask(masks: h5py.Group, split: str, names: list[bytes]) -> None:
    """Append demo ``names`` to mask ``split``, a resizable dataset (an older fixed-size one is made
    resizable once)."""
    if split in masks and masks[split].maxshape[0] is not None:  # fixed size (older files, robomimic)
        kept = list(masks[split][()])
        del masks[split]
        names = kept + names
    if split not in masks:
        masks.create_dataset(split, shape=(0,), maxshape=(None,), dtype=MASK_NAME, chunks=(1024,))
    ds = masks[split]
    ds.resize((ds.shape[0] + len(names),))
    if names:
        ds[-len(names) :] = np.array(names, dtype=MASK_NAME)
