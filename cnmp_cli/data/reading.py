"""The strict readers of a demonstration file: each HDF5 group, dataset and attribute checked before it is
read, so that anything malformed is one error line naming the file, the demo and the channel.

``cnmp_cli.data.format.load_demos`` reads a file with these: ``open_committed`` opens it as of its last
commit, ``read_demo`` reads and validates one ``/data/demo_<i>``, ``read_masks`` the filter keys.
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli.data.demo import Channel, Demo, Role
from cnmp_cli.data.files import check_name, release, try_lock
from cnmp_cli.data.journal import journal_path, recover
from cnmp_cli.errors import CnmpError


def demo_sort_key(name: str) -> tuple[int, str]:
    """``demo_<i>`` by its number ``i``, then anything else by name."""
    tail = name.rsplit("_", 1)[-1]
    return (int(tail), name) if tail.isdigit() else (1 << 30, name)


def json_attr(group: h5py.Group, key: str, path: Path, default):
    """The JSON attribute ``key`` of ``group`` decoded (``default`` when absent), or one error line."""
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


def infer_channels(path: Path, data: h5py.Group, demo_names: list[str]) -> list[Channel]:
    """Channels of a plain robomimic file, from the first demo's ``obs/`` group."""
    obs = open_group(data[demo_names[0]], "obs", f"{path}: {demo_names[0]}", "obs/<channel> datasets")
    channels = []
    for name in obs:
        ds = open_dataset(obs, name, f"{path}: {demo_names[0]}/obs", "(N, dim) values")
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


def open_group(parent: h5py.Group, key: str, where: str, expected: str) -> h5py.Group:
    """``parent[key]`` as a group, or one error line saying what it should hold."""
    return _member(parent, key, where, expected, group=True)


def open_dataset(parent: h5py.Group, key: str, where: str, expected: str) -> h5py.Dataset:
    """``parent[key]`` as a dataset of numbers, or one error line saying what it should hold."""
    item = _member(parent, key, where, expected, group=False)
    if item.dtype.kind not in "fiub" or item.shape is None:
        raise CnmpError(f"{where}/{key}: holds {item.dtype} values, expected numbers: {expected}")
    return item


def read_array(ds: h5py.Dataset, where: str, dtype=None) -> np.ndarray:
    """The whole of ``ds`` (its shape checked by the caller first), or one error line."""
    try:
        return np.asarray(ds[()], dtype=dtype)
    except MemoryError:
        raise CnmpError(f"{where}: {ds.shape} values do not fit in memory") from None
    except (OSError, ValueError, TypeError) as exc:
        raise CnmpError(f"{where}: cannot be read ({str(exc).splitlines()[0]})") from exc


def int_attr(group: h5py.HLObject, key: str, where: str, default: int) -> int:
    """The integer attribute ``key`` of ``group`` (``default`` when absent), or one error line."""
    if key not in group.attrs:
        return default
    value = np.asarray(group.attrs[key])
    number = value.shape == () and value.dtype.kind in "iuf" and np.isfinite(value)
    if not (number and value == np.floor(value)):
        raise CnmpError(f"{where}: attr {key!r} is {group.attrs[key]!r}, expected a whole number")
    return int(value)


def check_samples(ds: h5py.Dataset, n: int, where: str) -> None:
    """One error line unless ``ds`` holds ``n`` samples, (n, ...) like ``t``."""
    if not ds.shape or ds.shape[0] != n:
        raise CnmpError(f"{where}: {ds.shape[0] if ds.shape else 0} samples, expected {n} like t (ragged)")


def read_demo(path: Path, name: str, group: h5py.Group, channels: list[Channel], explicit_t: bool) -> Demo:
    """The demo ``group`` (``/data/<name>``) read and checked against ``channels``: ``t`` (N,) strictly
    increasing (the sample index when not ``explicit_t``), ``obs`` (N, dim) finite or (N, H, W[, C]) uint8,
    ``params`` (P,), ``actions`` (N, A), ``scene`` a JSON object."""
    where = f"{path}: {name}"
    obs_group = open_group(group, "obs", where, "obs/<channel> datasets")
    n = int_attr(group, "num_samples", where, -1)
    if explicit_t:
        t_data = open_dataset(group, "t", where, "(N,) times in seconds")
        if t_data.ndim != 1 or (n >= 0 and t_data.shape[0] != n):
            raise CnmpError(f"{where}/t: shape {t_data.shape}, expected ({max(n, 0) or 'N'},) times")
        t = read_array(t_data, f"{where}/t", np.float64)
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
        ds = open_dataset(obs_group, ch.name, f"{where}/obs", f"({n}, {ch.dim}) values of channel {ch.name}")
        at = f"{where}/obs/{ch.name}"
        check_samples(ds, n, at)
        if ch.role == "image":
            if ch.shape is not None and tuple(ds.shape[1:]) != tuple(ch.shape):
                raise CnmpError(f"{at}: image shape {ds.shape[1:]}, channels say {ch.shape}")
            if ds.dtype != np.uint8 or len(ds.shape) not in (3, 4):
                raise CnmpError(f"{at}: {ds.dtype} of shape {ds.shape}, expected (N, H, W[, C]) uint8 images")
            array = read_array(ds, at)
        else:
            dim = int(np.prod(ds.shape[1:], dtype=np.int64))
            if dim != ch.dim:  # checked before anything is read: a declared shape may be huge
                raise CnmpError(f"{at}: dim {dim}, channels say {ch.dim}")
            array = read_array(ds, at, np.float32).reshape(n, ch.dim)
            finite = np.isfinite(array)
            if not finite.all():
                row = int(np.flatnonzero(~finite.all(axis=1))[0])
                raise CnmpError(f"{at}: contains NaN or Inf at sample {row}")
        obs[ch.name] = array
    params = None
    param_dim = sum(c.dim for c in channels if c.role == "param")
    if param_dim:
        ds = open_dataset(group, "params", where, f"({param_dim},) task parameters")
        if ds.size != param_dim:
            raise CnmpError(f"{where}/params: {ds.size} values, channels say {param_dim}")
        params = read_array(ds, f"{where}/params", np.float32).reshape(-1)
        if not np.all(np.isfinite(params)):
            raise CnmpError(f"{where}/params: contains NaN or Inf")
    actions = None
    if "actions" in group:
        ds = open_dataset(group, "actions", where, f"({n}, A) commanded actions")
        check_samples(ds, n, f"{where}/actions")
        actions = read_array(ds, f"{where}/actions", np.float32)
        if not np.all(np.isfinite(actions)):
            raise CnmpError(f"{where}/actions: contains NaN or Inf")
    scene = json_attr(group, "scene", path, {})
    if not isinstance(scene, dict):
        raise CnmpError(f"{where}: attr 'scene' is {scene!r}, expected a JSON object")
    return Demo(name, t, obs, params, actions, scene)


@contextmanager
def open_committed(path: Path, wait_s: float = 30.0):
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


def read_masks(path: Path, f: h5py.File, known: set[str]) -> dict[str, list[str]]:
    """The filter keys under ``/mask``: {key: demo names}, each name checked against ``known``."""
    if "mask" not in f:
        return {}
    masks = {}
    for key in open_group(f, "mask", str(path), "filter keys (datasets of demo names)"):
        ds = f["mask"].get(key)
        if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "SOU" or ds.ndim != 1:
            raise CnmpError(f"{path}: /mask/{key} is not a list of demo names, expected (n,) strings")
        where = f"{path}: /mask/{key}"
        try:
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in read_array(ds, where)]
        except UnicodeDecodeError:
            raise CnmpError(f"{where} holds a name that is not text, expected demo names") from None
        missing = [n for n in names if n not in known]
        if missing:
            raise CnmpError(f"{path}: /mask/{key} names {missing[0]}, which is not in /data")
        masks[key] = names
    for a, b in (("train", "valid"), ("train", "test"), ("valid", "test")):
        both = sorted(set(masks.get(a, [])) & set(masks.get(b, [])), key=demo_sort_key)
        if both:
            raise CnmpError(f"{path}: {both[0]} is in /mask/{a} and in /mask/{b}, expected one of them")
    return masks
