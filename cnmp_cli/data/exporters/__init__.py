"""Exporters: this tool's demonstration files into other libraries' formats (LeRobot v3).

``export_lerobot("demos.h5", "dataset/")`` writes a LeRobot v3 folder that ``import_demos("lerobot", ...)``
reads back (see :mod:`cnmp_cli.data.exporters.lerobot`). The modules (pyarrow, av, h5py) load on first use.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

__all__ = ["EXPORTERS", "export_demos", "export_lerobot"]

# kind -> the module and function that write it
EXPORTERS: dict[str, tuple[str, str]] = {"lerobot": ("lerobot", "export_lerobot")}


def export_demos(kind: str, source: str | os.PathLike, out: str | os.PathLike, **options) -> Path:
    """Export the demonstration file ``source`` as ``kind`` (a key of ``EXPORTERS``) to ``out``."""
    from cnmp_cli.errors import CnmpError

    if kind not in EXPORTERS:
        raise CnmpError(f"export kind {kind!r}: expected one of {', '.join(EXPORTERS)}")
    module, name = EXPORTERS[kind]
    return getattr(importlib.import_module(f"cnmp_cli.data.exporters.{module}"), name)(source, out, **options)


def export_lerobot(source: str | os.PathLike, out_dir: str | os.PathLike, fps: float | None = None) -> Path:
    """Write ``source`` as the LeRobot v3 folder ``out_dir`` (see ``exporters.lerobot.export_lerobot``)."""
    return export_demos("lerobot", source, out_dir, fps=fps)
