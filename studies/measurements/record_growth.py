"""File size and time of growing recordings: is appending linear?

    python -m studies.measurements.record_growth [--counts 2000 10000 20000] [--repeats 3] \
        [--task obstacle2d] [--out DIR]

Records each count afresh ``--repeats`` times with ``cnmp record TASK --n-demos N`` (one process each, as a
user runs it) and prints a markdown table: the median wall time (and the range), the time per 1000 demos,
the file size, the bytes of the demos' arrays (t and every channel, uncompressed) and their ratio, and
the median time of one more commit to the finished file (one demo appended through ``DemoWriter``, as a
resumed recording commits). Linear appending keeps the per-demo column flat as N grows, and a commit's
cost independent of the file's size.
"""

import argparse
import gc
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cnmp_cli.data.format import Demo, DemoWriter, load_demos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[2000, 10000, 20000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--task", default="obstacle2d")
    parser.add_argument("--out", type=Path, default=None, help="keep the files here (default: a temp dir)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="record-growth-"))
    out.mkdir(parents=True, exist_ok=True)
    print(
        "| demos | record time, median (range) | time per 1000 demos | file size | arrays | size / arrays "
        "| one more commit |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for n in args.counts:
        path = out / f"{args.task}-{n}.h5"
        walls = []
        for _ in range(args.repeats):
            path.unlink(missing_ok=True)
            started = time.monotonic()
            command = [sys.executable, "-m", "cnmp_cli.cli", "record", args.task, "--n-demos", str(n)]
            subprocess.run([*command, "--out", str(path)], check=True, stdout=subprocess.DEVNULL)
            walls.append(time.monotonic() - started)
        wall = statistics.median(walls)
        demos = load_demos(path).demos
        arrays = sum(d.t.nbytes + sum(a.nbytes for a in d.obs.values()) for d in demos)
        size = path.stat().st_size
        commit = statistics.median(_one_commit(path) for _ in range(args.repeats))
        print(
            f"| {len(demos)} | {wall:.1f} s ({min(walls):.1f}–{max(walls):.1f}) "
            f"| {1000 * wall / len(demos):.2f} s | {size / 1e6:.1f} MB | {arrays / 1e6:.1f} MB "
            f"| {size / arrays:.2f} | {1000 * commit:.0f} ms |"
        )


def _one_commit(path: Path) -> float:
    """Seconds to commit one demo appended to ``path`` (the writer's opening read not counted)."""
    existing = load_demos(path)
    demo = existing.demos[0]
    writer = DemoWriter(path, existing.channels, existing.task, existing.env_args)  # reads the file
    del existing
    gc.collect()  # not a collection of what the read left, timed as the commit's
    started = time.monotonic()
    writer.append(Demo("", demo.t, demo.obs, scene=demo.scene))
    writer.close()  # the commit
    return time.monotonic() - started


if __name__ == "__main__":
    main()
