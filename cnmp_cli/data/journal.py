"""All-or-nothing, in-place commits to an HDF5 file: a rollback journal under h5py's file-object driver.

HDF5 has no transactions. Appending a demo rewrites some of the file's metadata in place (the group's
name index, the masks' chunk index, the superblock), and a process killed while HDF5 writes leaves a file
that no longer opens. ``JournaledFile`` is a file object for ``h5py.File`` whose writes stay in memory, in
pages, until ``commit``:

1. the committed bytes of every page about to be overwritten (or cut by a truncate) go to
   ``<file>.journal``, with a checksum, which is synced;
2. the pages go to the file (an exclusive ``flock`` on it, which HDF5's readers also take, keeps readers
   out for these milliseconds), which is synced;
3. the journal is deleted: the commit point.

A journal left by a crash between 1 and 3 is rolled back by ``recover``: the file returns to its last
commit, byte for byte. A commit writes what it adds and the metadata HDF5 touches, not the whole file, so
appending N demos costs time and space linear in N.
"""

from __future__ import annotations

import fcntl
import io
import os
import struct
import sys
import time
import zlib
from pathlib import Path

PAGE = 4096
MAGIC = b"CNMPJRN1"
_HEADER = struct.Struct("<8sQQ")  # magic, committed length, page count
_INDEX = struct.Struct("<Q")
_TRAILER = struct.Struct("<I8s")  # crc32 of what precedes, magic


def journal_path(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


class JournaledFile(io.RawIOBase):
    """A read/write view of ``path`` whose writes reach the file only through ``commit``."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_RDWR)
        self._committed = os.fstat(self._fd).st_size  # bytes on disk at the last commit
        self._floor = self._committed  # file bytes at or past this read as zeros (after a truncate)
        self._size = self._committed
        self._pos = 0
        self._pages: dict[int, bytearray] = {}

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def _read_page(self, index: int) -> bytearray:
        """Page ``index`` as the file has it (zeros past the file's end)."""
        start = index * PAGE
        on_disk = os.pread(self._fd, max(0, min(PAGE, self._floor - start)), start)
        return bytearray(on_disk.ljust(PAGE, b"\0"))

    def readinto(self, buffer) -> int:
        out = memoryview(buffer).cast("B")
        n = max(0, min(len(out), self._size - self._pos))
        done = 0
        while done < n:
            index, offset = divmod(self._pos + done, PAGE)
            page = self._pages.get(index)
            if page is None:
                page = self._read_page(index)
            chunk = min(PAGE - offset, n - done)
            out[done : done + chunk] = page[offset : offset + chunk]
            done += chunk
        self._pos += n
        return n

    def write(self, data) -> int:
        data = memoryview(data).cast("B")
        done = 0
        while done < len(data):
            index, offset = divmod(self._pos + done, PAGE)
            page = self._pages.get(index)
            if page is None:
                page = self._pages[index] = self._read_page(index)
            chunk = min(PAGE - offset, len(data) - done)
            page[offset : offset + chunk] = data[done : done + chunk]
            done += chunk
        self._pos += len(data)
        self._size = max(self._size, self._pos)
        return len(data)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        self._floor = min(self._floor, size)
        for index in [i for i in self._pages if i * PAGE >= size]:
            del self._pages[index]
        last = self._pages.get(size // PAGE)
        if last is not None:
            last[size % PAGE :] = bytes(PAGE - size % PAGE)
        self._size = size
        return size

    def flush(self) -> None:
        """Nothing reaches the file before ``commit``."""

    def commit(self) -> None:
        """Write every page to the file, all or nothing (see the module docstring)."""
        journal = journal_path(self.path)
        end = -(-self._committed // PAGE)  # pages holding committed bytes
        cut = range(self._floor // PAGE, end)  # pages a truncate below the committed size zeroes
        overwritten = sorted({i for i in self._pages if i < end} | set(cut))
        body = bytearray(_HEADER.pack(MAGIC, self._committed, len(overwritten)))
        for index in overwritten:
            start = index * PAGE
            original = os.pread(self._fd, min(PAGE, self._committed - start), start)
            body += _INDEX.pack(index) + original.ljust(PAGE, b"\0")
        body += _TRAILER.pack(zlib.crc32(body), MAGIC)
        with open(journal, "wb") as fh:
            fh.write(body)
            fh.flush()
            os.fsync(fh.fileno())
        sync_dir(self.path)
        _lock_exclusive(self._fd, self.path)  # waits for readers that have the file open
        try:
            if self._floor < self._committed:  # the bytes a truncate dropped read as zeros from now on
                os.ftruncate(self._fd, self._floor)
            for index in sorted(self._pages):
                start = index * PAGE
                os.pwrite(self._fd, bytes(self._pages[index][: max(0, min(PAGE, self._size - start))]), start)
            os.ftruncate(self._fd, self._size)
            os.fsync(self._fd)
            journal.unlink()
            sync_dir(self.path)
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        self._committed = self._floor = self._size
        self._pages.clear()

    def close(self) -> None:
        """Close the file; writes not committed are dropped."""
        if not self.closed:
            os.close(self._fd)
            self._pages.clear()
        super().close()


def recover(path: str | os.PathLike) -> bool:
    """Roll ``path`` back to its last commit if a crash left its journal; True if it did. The caller
    holds the file's writer lock. A journal that is not whole (cut short, or failing its checksum) was
    never followed by a write to the file, and is deleted."""
    path = Path(path)
    journal = journal_path(path)
    if not journal.exists():
        return False
    raw = journal.read_bytes()
    pages = _whole_journal(raw)
    if pages is not None:
        committed, entries = pages
        fd = os.open(path, os.O_RDWR)
        try:
            _lock_exclusive(fd, path)
            for index, original in entries:
                start = index * PAGE
                os.pwrite(fd, original[: min(PAGE, committed - start)], start)
            os.ftruncate(fd, committed)
            os.fsync(fd)
        finally:
            os.close(fd)  # releases the flock
    journal.unlink()
    sync_dir(path)
    return pages is not None


def _whole_journal(raw: bytes) -> tuple[int, list[tuple[int, bytes]]] | None:
    """The committed length and the (page index, original bytes) of a whole journal; None otherwise."""
    if len(raw) < _HEADER.size + _TRAILER.size:
        return None
    magic, committed, count = _HEADER.unpack_from(raw)
    size = _HEADER.size + count * (_INDEX.size + PAGE)
    if magic != MAGIC or len(raw) != size + _TRAILER.size:
        return None
    checksum, trailer = _TRAILER.unpack_from(raw, size)
    if trailer != MAGIC or checksum != zlib.crc32(raw[:size]):
        return None
    entries = []
    for k in range(count):
        at = _HEADER.size + k * (_INDEX.size + PAGE)
        entries.append((_INDEX.unpack_from(raw, at)[0], raw[at + _INDEX.size : at + _INDEX.size + PAGE]))
    return committed, entries


def _lock_exclusive(fd: int, path: Path, notice_after_s: float = 5.0) -> None:
    """An exclusive flock on ``fd``, waiting for the readers that have ``path`` open (said once on stderr
    after ``notice_after_s``)."""
    waited, told = 0.0, False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if waited >= notice_after_s and not told:
                print(f"{path}: waiting for a reader that has it open to close it", file=sys.stderr)
                told = True
            time.sleep(0.02)
            waited += 0.02


def sync_dir(path: Path) -> None:
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
