"""Facts about files that every writer needs: the writer's lock beside a file, and names that come from
files checked before they become paths."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from cnmp_cli.errors import CnmpError


def lock_path(path: Path) -> Path:
    """``<path>.lock``: held exclusively by the one process that writes ``path``."""
    return path.with_name(path.name + ".lock")


def lock(path: Path, holder: str = "cnmp record"):
    """An exclusive lock on ``<path>.lock``, held until ``release``; one clear error naming the holder
    when another process has it."""
    handle = try_lock(path, holder)
    if handle is None:
        raise CnmpError(busy_message(path, _holder_text(lock_path(path))))
    return handle


def busy_message(path: Path, holder: str) -> str:
    return f"{path}: {holder} is writing it; wait for it to finish or choose another --out"


def _holder_text(lock_file: Path) -> str:
    try:
        return lock_file.read_text().strip() or "another process"
    except OSError:
        return "another process"


def writer_of(path: Path) -> str | None:
    """Who is writing ``path`` now ("cnmp record (pid N)"), or None when no live process holds its lock.
    Reads only: no lock file is made where there is none."""
    lock_file = lock_path(Path(path))
    try:
        handle = open(lock_file)  # noqa: SIM115 (closed below)
    except OSError:
        return None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _holder_text(lock_file)
        except OSError:
            return None
        fcntl.flock(handle, fcntl.LOCK_UN)
    return None


def try_lock(path: Path, holder: str):
    """``<path>.lock`` locked exclusively and naming ``holder``, or None while another process holds it.
    The lock file is deleted by its holder before release, so a lock taken on a file that is no longer
    the one at its path (deleted meanwhile) is dropped and taken again."""
    lock_file = lock_path(path)
    while True:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(lock_file, "a+")  # noqa: SIM115 (held open for the whole recording)
        except OSError as exc:
            raise CnmpError(f"{path}: cannot write here ({exc.strerror})") from exc
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            return None
        try:
            same = os.stat(lock_file).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        handle.close()
    handle.seek(0)
    handle.truncate()
    handle.write(f"{holder} (pid {os.getpid()})")
    handle.flush()
    return handle


def release(handle) -> None:
    """Delete the lock file, then release its lock (in this order: see ``try_lock``)."""
    Path(handle.name).unlink(missing_ok=True)
    handle.close()


def name_error(name: object) -> str | None:
    """Why ``name`` (a channel, demo, task or key read from a file) cannot become one part of a path, or
    None when it can: a non-empty text without ``/``, ``\\``, control characters, and not ``.`` or ``..``."""
    if not isinstance(name, str) or not name:
        return "expected a non-empty name"
    if name in (".", "..") or any(c in "/\\" or ord(c) < 32 or ord(c) == 127 for c in name):
        return "expected a plain name (no /, \\, control characters, not . or ..)"
    return None


def check_name(name: object, what: str) -> str:
    """``name``, or one error line naming ``what`` it is (e.g. "file.h5: channel") and what was expected."""
    wrong = name_error(name)
    if wrong:
        raise CnmpError(f"{what} {name!r}: {wrong}")
    return name  # type: ignore[return-value]


def inside(root: Path, path: Path) -> Path:
    """``path``, after checking that it lies under ``root`` (a name from a file cannot lead out of it)."""
    if not Path(os.path.abspath(path)).is_relative_to(os.path.abspath(root)):
        raise CnmpError(f"{path}: outside the output folder {root}; a name in the file leads out of it")
    return path


def read_text(path: Path, expected: str) -> str:
    """The UTF-8 text of ``path``, or one error line saying that it holds binary data (a pickle, say)
    where ``expected`` belongs, or that it cannot be read."""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise CnmpError(f"{path}: not text (binary data), expected {expected}") from None
    except OSError as exc:
        raise CnmpError(f"{path}: cannot be read ({exc.strerror}), expected {expected}") from None
