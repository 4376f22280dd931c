"""In-place commits: a commit cut short at any point is rolled back, and readers see committed demos only."""

import subprocess
import sys
import time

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


def test_readers_during_a_recording_see_whole_commits_only(tmp_path):
    out = tmp_path / "o.h5"
    args = [sys.executable, "-m", "cnmp_cli.cli", "record", "obstacle2d", "--n-demos", "200000"]
    proc = subprocess.Popen([*args, "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        counts = []
        deadline = time.monotonic() + 60
        while len(counts) < 15 and time.monotonic() < deadline:
            if out.exists():
                demos = load_demos(out)
                named = demos.masks["train"] + demos.masks.get("valid", [])
                assert sorted(named) == sorted(d.name for d in demos.demos)  # every demo in one mask
                assert all(d.num_samples == 300 for d in demos.demos)
                counts.append(len(demos.demos))
            time.sleep(0.1)
    finally:
        proc.kill()
        proc.wait()
    assert len(counts) == 15 and counts == sorted(counts) and counts[-1] > counts[0]
