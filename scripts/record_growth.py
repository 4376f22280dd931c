"""File size and time of growing recordings: is appending linear?

    python scripts/record_growth.py [--counts 2000 10000 20000] [--task obstacle2d] [--out DIR]

Records each count afresh with ``cnmp record TASK --n-demos N`` (one process each, as a user runs it) and
prints a markdown table: wall time, file size, the bytes of the demos' arrays (t and every channel,
uncompressed), their ratio and the time and size per demo. Linear appending keeps the per-demo columns
flat as N grows.
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cnmp_cli.data.format import load_demos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[2000, 10000, 20000])
    parser.add_argument("--task", default="obstacle2d")
    parser.add_argument("--out", type=Path, default=None, help="keep the files here (default: a temp dir)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="record-growth-"))
    out.mkdir(parents=True, exist_ok=True)
    print("| demos | record time | time per 1000 demos | file size | arrays | size / arrays |")
    print("| --- | --- | --- | --- | --- | --- |")
    for n in args.counts:
        path = out / f"{args.task}-{n}.h5"
        path.unlink(missing_ok=True)
        started = time.monotonic()
        command = [sys.executable, "-m", "cnmp_cli.cli", "record", args.task, "--n-demos", str(n)]
        subprocess.run([*command, "--out", str(path)], check=True, stdout=subprocess.DEVNULL)
        wall = time.monotonic() - started
        demos = load_demos(path).demos
        arrays = sum(d.t.nbytes + sum(a.nbytes for a in d.obs.values()) for d in demos)
        size = path.stat().st_size
        print(
            f"| {len(demos)} | {wall:.1f} s | {1000 * wall / len(demos):.2f} s | {size / 1e6:.1f} MB "
            f"| {arrays / 1e6:.1f} MB | {size / arrays:.2f} |"
        )


if __name__ == "__main__":
    main()
