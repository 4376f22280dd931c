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

The in-memory records (``Channel``, ``Demo``) are in :mod:`cnmp_cli.data.demo`, the strict readers in
:mod:`cnmp_cli.data.reading`, what ``cnmp inspect`` shows in :mod:`cnmp_cli.data.summary`; this module
holds ``DemoSet`` and the public load/save API, and re-exports the rest for its users.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli.data.demo import ROLES, SM_ROLES, Channel, Demo, Role, offsets, sample_index
from cnmp_cli.data.files import check_name, lock, release
from cnmp_cli.data.journal import JournaledFile, recover, sync_dir
from cnmp_cli.data.reading import (
    demo_sort_key,
    infer_channels,
    int_attr,
    json_attr,
    open_committed,
    open_group,
    read_demo,
    read_masks,
)
from cnmp_cli.data.summary import DemoLine, DemoSummary, summarize
from cnmp_cli.errors import CnmpError

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "ROLES",
    "SM_ROLES",
    "Channel",
    "Demo",
    "DemoLine",
    "DemoSet",
    "DemoSummary",
    "DemoWriter",
    "Role",
    "load_demos",
    "offsets",
    "require_file",
    "sample_index",
]

FORMAT_NAME = "cnmp-demos"
FORMAT_VERSION = 1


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
        return summarize(self.channels, self.demos, self.masks)

    def split(self, key: str) -> list[Demo]:
        """The demos of filter key ``key`` (all demos when the file has no such mask)."""
        if key not in self.masks:
            return list(self.demos)
        names = set(self.masks[key])
        return [d for d in self.demos if d.name in names]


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
    with open_committed(path) as f:
        if "data" not in f:
            raise CnmpError(f"{path}: missing group /data, expected /data/demo_<i> groups")
        data = open_group(f, "data", str(path), "/data/demo_<i> groups")
        version = int_attr(data, "format_version", f"{path}: /data", FORMAT_VERSION)
        if version < 1:
            raise CnmpError(f"{path}: format_version {version}, expected a version >= 1")
        if version > FORMAT_VERSION:
            raise CnmpError(
                f"{path}: written by a newer cnmp (format_version {version}); this cnmp reads format_version "
                f"{FORMAT_VERSION} and older: upgrade cnmp to read it"
            )
        demo_names = sorted((k for k in data if isinstance(data.get(k), h5py.Group)), key=demo_sort_key)
        explicit = "channels" in data.attrs
        if not demo_names and not explicit:
            raise CnmpError(f"{path}: /data holds no demo_<i> groups")
        if explicit:
            raw = json_attr(data, "channels", path, [])
            if not isinstance(raw, list) or not raw:
                raise CnmpError(f"{path}: /data attr 'channels' must be a non-empty JSON list")
            channels = [Channel.from_json(item, f"{path}: /data attr channels") for item in raw]
        else:
            channels = infer_channels(path, data, demo_names)
        if len({c.name for c in channels}) != len(channels):
            raise CnmpError(f"{path}: /data attr channels names a channel twice")
        if not any(c.role in SM_ROLES for c in channels):
            raise CnmpError(f"{path}: no motor or sensor channel, expected at least one to predict")
        task, env_args = (json_attr(data, key, path, {}) for key in ("task", "env_args"))
        for key, value in (("task", task), ("env_args", env_args)):
            if not isinstance(value, dict):
                raise CnmpError(f"{path}: /data attr {key!r} is {value!r}, expected a JSON object")
        if "name" in task:
            check_name(task["name"], f"{path}: /data attr task: name")  # runs/<task>/ is named after it
        demos = [read_demo(path, name, data[name], channels, explicit) for name in demo_names]
        return DemoSet(path, channels, demos, read_masks(path, f, set(demo_names)), task, env_args)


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
