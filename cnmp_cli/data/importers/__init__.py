"""Importers: users' own demonstrations (LeRobot, ROS bags, CSV, robomimic) into this tool's HDF5 format.

``import_demos("rosbag", "run1/", "demos.h5", mapping=parse_mapping(["/joint_states=q:motor"]))``
reads the source, names its streams as channels, writes the demos through ``DemoWriter`` to a temporary
file, validates it with ``load_demos`` and renames it to ``out``; on an error nothing is left at ``out``.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from cnmp_cli.errors import CnmpError

if TYPE_CHECKING:
    from cnmp_cli.data.importers.channels import ChannelMapping
    from cnmp_cli.data.importers.common import ImportReport
    from cnmp_cli.data.importers.source import ReadOptions, Source

__all__ = ["IMPORTERS", "ImportReport", "import_demos", "parse_mapping"]
COMMON = "cnmp_cli.data.importers.common"  # loads h5py: imported on first use, so the CLI starts light
LAZY = {"ImportReport": COMMON, "parse_mapping": "cnmp_cli.data.importers.channels"}  # name -> its module


def __getattr__(name: str):
    if name in LAZY:
        return getattr(importlib.import_module(LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _lazy(module: str, name: str) -> Callable[[Path, ReadOptions], Source]:
    """A reader that imports its module (and so pyarrow, av or rosbags) on first use, not at start-up."""

    def open_source(path: Path, options: ReadOptions) -> Source:
        return getattr(importlib.import_module(f"cnmp_cli.data.importers.{module}"), name)(path, options)

    open_source.__name__ = name
    return open_source


# kind -> reader of a source path
IMPORTERS: dict[str, Callable[[Path, ReadOptions], Source]] = {
    "lerobot": _lazy("lerobot", "open_lerobot"),
    "rosbag": _lazy("rosbag", "open_rosbag"),
    "csv": _lazy("csv", "open_csv_folder"),
    "robomimic": _lazy("robomimic", "open_robomimic"),
}


def _exported_by_cnmp(folder: Path) -> bool:
    """Whether a LeRobot folder's ``meta/info.json`` holds the channels ``cnmp export-data`` wrote."""
    import json

    try:
        return "cnmp" in json.loads((folder / "meta" / "info.json").read_text())
    except (OSError, ValueError):
        return False


def import_demos(
    kind: str,
    source: str | os.PathLike,
    out: str | os.PathLike,
    *,
    mapping: ChannelMapping | None = None,
    params: list[str] | None = None,
    rate_hz: float = 30.0,
    split_gap_s: float | None = None,
    image_size: int = 32,
    valid_fraction: float = 0.2,
    seed: int = 0,
    test_fraction: float = 0.0,
) -> ImportReport:
    """Import the demonstrations at ``source`` (of ``kind``, a key of ``IMPORTERS``) into the file ``out``.

    ``mapping`` {source name: (channel, role or None)} picks and names the channels (``parse_mapping`` reads
    ``--map`` items); without it every supported stream becomes a channel with a default name and role.
    ``params`` names episode metadata or streams constant over a demo whose values become gamma.
    ``rate_hz`` and ``split_gap_s`` resample and cut ROS bags; ``image_size`` is the side of video frames.
    A seeded ``valid_fraction`` of the demos (at least one of two or more) is masked valid, a seeded
    ``test_fraction`` of the others test (never trained or validated on).
    """
    if kind not in IMPORTERS:
        raise CnmpError(f"import kind {kind!r}: expected one of {', '.join(IMPORTERS)}")
    path = Path(source)
    if not path.exists():
        raise CnmpError(f"{path}: no such file or folder, expected a {kind} source")
    if kind == "lerobot" and mapping is None and params is None:  # a folder cnmp exported: its own channels
        from cnmp_cli.data.exporters.lerobot import import_options

        exported = import_options(path) if _exported_by_cnmp(path) else {}
        mapping, params = exported.get("mapping"), exported.get("params")
        image_size = exported.get("image_size", image_size)
    return importlib.import_module(COMMON).write_import(
        lambda options: IMPORTERS[kind](path, options),
        out,
        mapping=mapping,
        params=params,
        rate_hz=rate_hz,
        split_gap_s=split_gap_s,
        image_size=image_size,
        valid_fraction=valid_fraction,
        seed=seed,
        test_fraction=test_fraction,
    )
