"""In-place commits: a commit cut short at any point is rolled back, and readers see committed demos only."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cnmp_cli import Channel, Demo, DemoWriter, load_demos
from cnmp_cli.data.journal import journal_path

CHANNELS = [Channel("y", 2, "motor")]

CRASHING_COMMIT = """
import os, sys
import numpy as np
import cnmp_cli.data.journal as journal
from cnmp_cli import Channel, Demo, DemoWriter

path, crash_at = sys.argv[1], int(sys.argv[2])
calls = [0]
real_pwrite = os.pwrite

def pwrite(fd, data, offset):  # the process dies before its crash_at-th page reaches the file
    calls[0] += 1
    if calls[0] > crash_at:
        os._exit(9)
    return real_pwrite(fd, data, offset)

journal.os.pwrite = pwrite
with DemoWriter(path, [Channel("y", 2, "motor")], {"name": "handmade"}) as writer:
    for i in range(3, 40):
        writer.append(Demo("", np.arange(50.0), {"y": np.full((50, 2), i, dtype=np.float32)}))
"""


def _demo(i: int) -> Demo:
    return Demo("", np.arange(50.0), {"y": np.full((50, 2), i, dtype=np.float32)})


@pytest.mark.parametrize("crash_at", [0, 1, 5, 1000])
def test_a_commit_cut_short_anywhere_is_rolled_back_to_the_last_commit(tmp_path, crash_at):
    path = tmp_path / "demos.h5"
    with DemoWriter(path, CHANNELS, {"name": "handmade"}) as writer:
        for i in range(3):
            writer.append(_demo(i))
    committed = path.read_bytes()
    script = tmp_path / "crash.py"
    script.write_text(CRASHING_COMMIT)
    code = subprocess.run([sys.executable, str(script), str(path), str(crash_at)]).returncode
    if crash_at == 1000:  # no crash: the whole commit lands
        assert code == 0 and not journal_path(path).exists()
        assert len(load_demos(path).demos) == 40
        return
    assert code == 9 and journal_path(path).exists()  # killed inside the commit
    if crash_at > 0:
        assert path.read_bytes() != committed  # pages of the new commit reached the file
    demos = load_demos(path)  # rolls the journal back
    assert not journal_path(path).exists()
    assert path.read_bytes() == committed
    assert [d.obs["y"][0, 0] for d in demos.demos] == [0, 1, 2]
    with DemoWriter(path, CHANNELS, {"name": "handmade"}) as writer:  # and the file resumes
        assert writer.count == 3
        writer.append(_demo(3))
    assert demos.masks["train"] == ["demo_0", "demo_1", "demo_2"]
    assert len(load_demos(path).demos) == 4


def test_a_journal_cut_short_before_the_file_was_touched_is_dropped(tmp_path):
    path = tmp_path / "demos.h5"
    with DemoWriter(path, CHANNELS, {"name": "handmade"}) as writer:
        for i in range(3):
            writer.append(_demo(i))
    committed = path.read_bytes()
    journal_path(path).write_bytes(b"CNMPJRN1" + bytes(20))  # its header only: cut before its pages
    assert len(load_demos(path).demos) == 3
    assert not journal_path(path).exists() and path.read_bytes() == committed


PAUSED_COMMIT = """
import os, sys, time
import numpy as np
import cnmp_cli.data.journal as journal
from cnmp_cli import Channel, Demo, DemoWriter

path, marker = sys.argv[1], sys.argv[2]
real = journal._lock_exclusive

def paused(fd, p, notice_after_s=5.0):  # the journal is written: stop before the pages go out
    open(marker, "w").close()
    time.sleep(2.0)
    real(fd, p, notice_after_s)

journal._lock_exclusive = paused
with DemoWriter(path, [Channel("y", 2, "motor")], {"name": "handmade"}) as writer:
    for i in range(3, 40):
        writer.append(Demo("", np.arange(50.0), {"y": np.full((50, 2), i, dtype=np.float32)}))
"""


def test_a_reader_waits_for_a_live_commit_and_leaves_its_journal_alone(tmp_path):
    path, marker = tmp_path / "demos.h5", tmp_path / "paused"
    with DemoWriter(path, CHANNELS, {"name": "handmade"}) as writer:
        for i in range(3):
            writer.append(_demo(i))
    script = tmp_path / "paused.py"
    script.write_text(PAUSED_COMMIT)
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(marker)])
    try:
        for _ in range(600):
            if marker.exists():
                break
            time.sleep(0.02)
        assert marker.exists() and journal_path(path).exists()  # mid-commit: journal written, pages not
        started = time.monotonic()
        demos = load_demos(path)  # must neither roll the live commit back nor read it half-applied
        assert time.monotonic() - started > 0.5  # it waited for the commit
    finally:
        code = proc.wait(timeout=60)
    assert code == 0
    assert len(demos.demos) == 40 and len(load_demos(path).demos) == 40


def test_a_truncate_below_the_committed_size_rolls_back_and_commits_exactly(tmp_path):
    from cnmp_cli.data.journal import JournaledFile, recover

    path = tmp_path / "raw.bin"
    original = bytes(range(256)) * 64  # 16 KiB: four pages
    path.write_bytes(original)
    with JournaledFile(path) as raw:  # cut into the second page, then extend past the old end
        raw.truncate(5000)
        raw.seek(9000)
        raw.write(b"xyz")
        raw.seek(0)
        seen = raw.read()
        assert seen[:5000] == original[:5000] and seen[5000:9000] == bytes(4000) and seen[9000:] == b"xyz"
        raw.commit()
    assert path.read_bytes() == seen  # what the file object showed is what the file holds

    path.write_bytes(original)  # the process dies after the pages went out, before the journal went
    real_unlink = Path.unlink

    def dies_first(self, *args, **kwargs):
        if self == journal_path(path):
            raise KeyboardInterrupt
        return real_unlink(self, *args, **kwargs)

    with JournaledFile(path) as raw, pytest.MonkeyPatch.context() as patch:
        patch.setattr(Path, "unlink", dies_first)
        raw.truncate(100)
        with pytest.raises(KeyboardInterrupt):
            raw.commit()
    assert path.stat().st_size == 100 and journal_path(path).exists()
    assert recover(path) and path.read_bytes() == original  # every byte the truncate cut comes back


def test_a_journal_whose_checksum_fails_is_dropped_without_touching_the_file(tmp_path):
    from cnmp_cli.data.journal import recover

    path = tmp_path / "raw.bin"
    original = bytes(range(256)) * 32
    path.write_bytes(original)
    header = b"CNMPJRN1" + (8192).to_bytes(8, "little") + (1).to_bytes(8, "little")
    page = (0).to_bytes(8, "little") + bytes(4096)  # a page of zeros, as an OS crash could leave it
    journal_path(path).write_bytes(header + page + (12345).to_bytes(4, "little") + b"CNMPJRN1")
    assert not recover(path)
    assert path.read_bytes() == original and not journal_path(path).exists()
