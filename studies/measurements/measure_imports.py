"""The size of each importer's test source (built by the test fixtures' helpers) and its import time,
median of 5: python -m studies.measurements.measure_imports"""

import shutil
import statistics
import tempfile
import time
from pathlib import Path

from cnmp_cli.data.importers import import_demos
from tests.data import test_importers as T

root = Path(tempfile.mkdtemp(prefix="cnmp-imports-"))
shutil.rmtree(root, ignore_errors=True)
root.mkdir()


def size(p):
    return (
        sum(f.stat().st_size for f in Path(p).rglob("*") if f.is_file())
        if Path(p).is_dir()
        else Path(p).stat().st_size
    )


sources = {}
csv = root / "csv"
csv.mkdir()
for k, n in enumerate([5, 7, 6]):
    T.write_csv(csv / f"run_{k}.csv", "t,pos_0,pos_1,force,goal_0,goal_1", T.csv_rows(n, goal=k, offset=k))
sources["csv"] = (csv, {})
lr = T.write_lerobot(root / "lerobot", video_frames=None)
sources["lerobot"] = (lr, {"params": ["goal"], "image_size": 16})
bag = T.write_bag(
    root / "bag",
    "mcap",
    {
        "/joint_states": ("joint", T.ramp(0.0, 2.0, 100.0, lambda s: [s, 2 * s])),
        "/wrench": ("wrench", T.ramp(0.0, 2.0, 40.0, lambda s: [s] * 6)),
    },
)
sources["rosbag (MCAP)"] = (bag, {})
rm = T.write_robomimic(root / "robomimic.h5", [20, 30, 25], [1])
sources["robomimic"] = (rm, {})
for kind, (src, opts) in sources.items():
    times = []
    for i in range(5):
        out = root / f"out_{kind.split()[0]}_{i}.h5"
        t0 = time.perf_counter()
        rep = import_demos(kind.split()[0], src, out, **opts)
        times.append(time.perf_counter() - t0)
    median_ms = statistics.median(times) * 1000
    print(f"| {kind} | {size(src) / 1024:.1f} KiB | {rep.num_demos} demos | {median_ms:.0f} ms |")
