"""Files the commands write, told apart by the marker each writes, so that no command replaces a file of
another kind (a demo file, a prediction, a rollout, an export, a report folder) unless ``--force`` says so.

Markers: HDF5 files carry a ``format`` attribute (``/data`` for demo files, the root for the others); a
prediction CSV starts with ``t,`` and has ``_mean`` columns; an export's JSON has ``"format"``; a plot's PNG
names cnmp in its Software text; a report folder holds ``summary.json``, a comparison folder a
``comparison.json`` with its ``"format"``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from cnmp_cli.data.files import busy_message, writer_of
from cnmp_cli.errors import CnmpError

DEMOS = "cnmp-demos"
LEVER_UP = "cnmp-lever-up"
PREDICTION = "cnmp-prediction"
ERRORS = "cnmp-errors"  # the per-demo errors of `cnmp predict --split`
ROLLOUT = "cnmp-rollout"
EXPORT = "cnmp-export"
REPORTS = "cnmp-reports"
PLOT = "cnmp-plot"  # a PNG of predict --plot / execute --plot (its Software text says so)
COMPARISON = "cnmp-comparison"  # a folder of `cnmp compare`, told by its comparison.json


def kind_of(path: Path) -> str | None:
    """The kind of an existing file or folder (None: not one of this tool's, or unreadable)."""
    path = Path(path)
    if path.is_dir():
        if (path / "summary.json").exists():
            return REPORTS
        return COMPARISON if kind_of(path / "comparison.json") == COMPARISON else None
    suffix = path.suffix.lower()
    try:
        if suffix in (".h5", ".hdf5"):
            import h5py

            with h5py.File(path, "r") as f:
                for where in (f, f.get("data")):
                    if where is not None and "format" in where.attrs:
                        value = where.attrs["format"]
                        return value.decode() if isinstance(value, bytes) else str(value)
                return DEMOS if "data" in f else None
        if suffix == ".csv":
            header = path.open(encoding="utf-8", errors="replace").readline()
            if header.startswith("demo,") and header.rstrip().endswith(",all_mae"):
                return ERRORS
            return PREDICTION if header.startswith("t,") and "_mean" in header else None
        if suffix == ".npz":
            import numpy as np

            with np.load(path) as data:
                return PREDICTION if {"t", "mean", "std"} <= set(data.files) else None
        if suffix == ".json":
            return json.loads(path.read_text()).get("format")
        if suffix == ".png":
            from PIL import Image

            with Image.open(path) as image:
                return PLOT if image.text.get("Software") == PLOT else None
    except (OSError, ValueError, UnicodeDecodeError, AttributeError):
        return None
    return None


FOLDER_KINDS = (REPORTS, COMPARISON)  # what a command writes as a folder; every other kind is one file


def claim(path: Path, kind: str, force: bool = False, *, remove: bool = False) -> None:
    """Make sure writing ``path`` as ``kind`` replaces nothing else: an existing file of another kind is an
    error unless ``force``. With ``remove`` (right before writing, once every other check has passed) such
    a file is then removed; without it nothing is touched, so that a later error keeps it. A folder is
    never replaced by a file, and a file that another process is writing is never replaced, with or
    without ``force``: the error names the writer."""
    path = Path(path)
    if path.is_dir() and kind not in FOLDER_KINDS:
        raise CnmpError(f"{path}: is a folder, expected a file name (--force replaces files, never folders)")
    if not path.exists() or (path.is_dir() and not any(path.iterdir())):
        return
    found = kind_of(path)
    if found == kind:
        return  # the command's own kind: it resumes, appends or refuses it itself
    writer = writer_of(path)
    if writer:
        raise CnmpError(busy_message(path, writer))
    if not force:
        what = f"a {found} file" if found else "not a file this command writes"
        raise CnmpError(f"{path}: exists and is {what}; choose another path or pass --force to replace it")
    if path.is_dir():
        raise CnmpError(f"{path}: is a folder of other files; --force replaces files, never folders")
    if remove:
        path.unlink()


def claim_export(out: Path, force: bool = False, *, remove: bool = False) -> None:
    """``claim`` for an export: its ``.json`` (of kind EXPORT), and the program file with its ``.data``
    beside it, which are this command's only where that ``.json`` is."""
    out = Path(out)
    meta = out.with_suffix(".json")
    ours = meta.exists() and kind_of(meta) == EXPORT
    claim(meta, EXPORT, force, remove=remove)
    for path in (out, out.with_name(out.name + ".data")):
        if path.is_dir():
            raise CnmpError(f"{path}: is a folder, expected a file name")
        if path.exists() and not ours:
            if not force:
                raise CnmpError(
                    f"{path}: exists and is not a file this command writes (no export .json beside it); "
                    "choose another path or pass --force to replace it"
                )
            if remove:
                path.unlink()


def check_output(path: Path, suffixes: tuple[str, ...], option: str) -> None:
    """An output path the command can write: one of ``suffixes``, not a folder, in a folder it can create.
    Checked before any work, so that nothing is computed only to be lost."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise CnmpError(f"{option} {path}: unknown suffix {path.suffix!r}, expected {' or '.join(suffixes)}")
    if path.is_dir():
        raise CnmpError(
            f"{option} {path}: is a folder, expected a file name ending in {' or '.join(suffixes)}"
        )
    check_writable(path, option)


def check_writable(path: Path, option: str) -> None:
    """One error line unless a file can be made where ``path`` goes (in its nearest existing folder): tried
    with a nameless temporary file, which also catches what permission bits do not (a root user, a
    read-only mount, /proc)."""
    parent = Path(os.path.abspath(path)).parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise CnmpError(f"{option} {path}: {parent} is a file, expected a folder")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise CnmpError(f"{option} {path}: cannot write in {parent} ({exc.strerror})") from None
