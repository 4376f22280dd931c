"""A cnmp demonstration file as a LeRobot v3 dataset folder, written with pyarrow and PyAV (not ``lerobot``).

The layout is the one :mod:`cnmp_cli.data.importers.lerobot` reads, so that importing the folder gives back
the file's arrays::

    meta/info.json                         codebase_version "v3.0", fps, features, totals, path templates,
                                           and a "cnmp" key with what LeRobot has no place for (below)
    meta/stats.json                        mean/std/min/max/count of every feature
    meta/tasks.parquet                     the task (index "task") and its task_index
    meta/episodes/chunk-000/file-000.parquet   one row per demo: locations, length, tasks, params
    data/chunk-000/file-000.parquet        one row per frame: timestamp, frame_index, episode_index, index,
                                           task_index and the features
    videos/<key>/chunk-000/file-000.mp4    the frames of every demo one after another

Channel ``c`` (motor or sensor, (N, dim) float32) -> feature ``observation.c``, a float32 column (a scalar for
dim 1, a list of dim numbers otherwise); image channel ``c`` ((N, H, W[, C]) uint8) -> video feature
``observation.c``, lossless H.264 in RGB (libx264rgb, qp 0; grayscale is written as RGB); ``Demo.actions``
(N, A) -> ``action``; param channel ``p`` (gamma) -> the episode column ``p`` (a number or a list), which the
importer reads back with ``params=["p", ...]``.

``info["cnmp"]`` holds the source path, task, env_args, the channels with their roles and feature or column
(``import_options`` turns them into the importer's ``mapping``/``params``), the masks as episode indices
(``{"train": [0, 2], "valid": [1]}``: the importer draws its own split, it has no way to read these), and per
demo its name, scene, first time ``t0`` and whether it was resampled.

Each demo is put on the clock in :mod:`~cnmp_cli.data.exporters.lerobot_episodes`, the files are written in
:mod:`~cnmp_cli.data.exporters.lerobot_folder`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from cnmp_cli.data.exporters.lerobot_episodes import checked_fps, median_rate, on_clock
from cnmp_cli.data.exporters.lerobot_folder import write_dataset
from cnmp_cli.data.format import Channel, load_demos
from cnmp_cli.errors import CnmpError


def export_lerobot(source: str | os.PathLike, out_dir: str | os.PathLike, fps: float | None = None) -> Path:
    """Write the demonstration file ``source`` as the LeRobot v3 dataset folder ``out_dir``; return it.

    LeRobot stores frames at one fixed ``fps`` (default: the median sample rate of the file, 1 / the median
    step of all demos' ``t``). A demo whose steps are already 1/fps (within 0.1 ms or 0.1 % of a step) keeps
    its own samples; any other demo is resampled onto 0, 1/fps, ... up to its last time (channels and
    actions linearly, images by the nearest sample). Timestamps start each episode at 0 (the demo's first
    time is kept in ``info["cnmp"]``) and are float32 as in LeRobot.

    ``out_dir`` must not exist or be an empty folder. The folder is written next to it under a temporary
    name and renamed at the end, so an error leaves nothing behind.
    """
    source, out_dir = Path(source), Path(out_dir)
    if out_dir.exists() and not (out_dir.is_dir() and not any(out_dir.iterdir())):
        raise CnmpError(f"{out_dir}: exists and is not an empty folder; choose another output or delete it")
    demo_set = load_demos(source)
    if not demo_set.demos:
        raise CnmpError(f"{source}: holds no demonstrations to export")
    fps = median_rate(demo_set) if fps is None else checked_fps(fps)
    episodes = [on_clock(demo_set, demo, fps) for demo in demo_set.demos]
    made = [p for p in (out_dir.parent, *out_dir.parent.parents) if not p.exists()]  # deepest first
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".exporting", dir=out_dir.parent))
    except OSError as exc:
        raise CnmpError(f"{out_dir}: cannot write in {out_dir.parent} ({exc.strerror})") from None
    try:
        write_dataset(tmp, demo_set, episodes, fps)
        if out_dir.exists():
            out_dir.rmdir()  # empty (checked above); fails if something was put there meanwhile
        os.replace(tmp, out_dir)
    except OSError as exc:
        _undo(tmp, made)
        raise CnmpError(f"{out_dir}: could not be written ({exc})") from exc
    except BaseException:
        _undo(tmp, made)
        raise
    return out_dir


def _undo(tmp: Path, made: list[Path]) -> None:
    """Remove the half-written ``tmp`` and the folders ``made`` for it (deepest first) that are empty."""
    shutil.rmtree(tmp, ignore_errors=True)
    for folder in made:
        try:
            folder.rmdir()
        except OSError:
            return


def import_options(folder: str | os.PathLike) -> dict:
    """The ``import_demos("lerobot", folder, ...)`` keywords that give back an exported file's channels.

    Returns ``{"mapping": {feature: (channel, role)}, "params": [column, ...], "image_size": S}`` from
    ``info["cnmp"]`` (``image_size`` only when every image channel is S x S).
    """
    info_path = Path(folder) / "meta" / "info.json"
    try:
        cnmp = json.loads(info_path.read_text())["cnmp"]
        channels = [(Channel.from_json(item, str(info_path)), item["key"]) for item in cnmp["channels"]]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise CnmpError(f"{info_path}: not a LeRobot folder written by cnmp export ({exc})") from exc
    options: dict = {
        "mapping": {key: (ch.name, ch.role) for ch, key in channels if ch.role != "param"},
        "params": [key for ch, key in channels if ch.role == "param"],
    }
    sides = {s for ch, _ in channels if ch.role == "image" and ch.shape for s in ch.shape[:2]}
    if len(sides) == 1:
        options["image_size"] = sides.pop()
    return options
