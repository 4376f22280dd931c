"""Parallel recording (``record --workers``): the same arrays as a serial run, a dead worker is one clear
error that keeps the complete demos, and the Ray backend runs the same jobs."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from cnmp_cli import load_demos, record
from cnmp_cli.record import DemoJob, make_demo
from cnmp_cli.tasks import close_open_tasks


def _arrays(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of an HDF5 file by its path."""
    out = {}

    def keep(name, obj):
        if isinstance(obj, h5py.Dataset):
            out[name] = obj[()]

    with h5py.File(path) as f:
        f.visititems(keep)
    return out


def _assert_same_arrays(a: Path, b: Path) -> None:
    left, right = _arrays(a), _arrays(b)
    assert sorted(left) == sorted(right)
    for name in left:
        assert np.array_equal(left[name], right[name]), name


@pytest.mark.parametrize("task, n_demos", [("obstacle2d", 40), ("ur10-pick-place", 5)])
def test_two_workers_write_the_arrays_of_a_serial_run(tmp_path, task, n_demos):
    serial = record(task, tmp_path / "serial.h5", n_demos=n_demos, n_valid=1, seed=3)
    parallel = record(task, tmp_path / "parallel.h5", n_demos=n_demos, n_valid=1, seed=3, workers=2)
    assert parallel.recorded == serial.recorded == n_demos + 1
    _assert_same_arrays(serial.path, parallel.path)


def _loky_workers(pid: int) -> list[int]:
    """The loky worker processes under ``pid``."""
    children = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        children += [int(c) for c in (task / "children").read_text().split()]
    return [c for c in children if b"popen_loky_posix" in Path(f"/proc/{c}/cmdline").read_bytes()]


def test_a_worker_that_dies_is_one_line_exit_75_and_the_file_keeps_complete_demos(tmp_path):
    out = tmp_path / "o.h5"
    args = [sys.executable, "-m", "cnmp_cli.cli", "record", "ur10-pick-place", "--n-demos", "40"]
    args += ["--n-valid", "0", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not out.exists() and time.monotonic() < deadline:  # the first commit
        time.sleep(0.05)
    workers = _loky_workers(proc.pid)
    assert workers, "no worker processes found"
    subprocess.run(["kill", "-9", str(workers[0])])
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 75, err
    lines = [line for line in err.splitlines() if line.strip() and "record ur10-pick-place" not in line]
    assert len(lines) == 1 and "a worker process died" in lines[0], err
    assert "run the same command to resume" in lines[0]
    kept = load_demos(out)
    assert 1 <= len(kept.demos) < 40 and kept.masks["train"] == [d.name for d in kept.demos]
    assert not out.with_name("o.h5.lock").exists()
    # complete demos only: each kept demo is the one a fresh process makes
    last = len(kept.demos) - 1
    fresh = make_demo(DemoJob("ur10-pick-place", (), last, "train", 40, None, 0))
    close_open_tasks()
    assert np.array_equal(kept.demos[last].obs["joints"], fresh.demo.obs["joints"])
    resumed = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert len(load_demos(out).demos) == 40


def test_the_ray_backend_runs_the_same_jobs_on_a_local_ray_instance(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    import ray

    try:
        on_ray = record("tanh-blend", tmp_path / "ray.h5", n_demos=12, workers=2, backend="ray")
    finally:
        ray.shutdown()
    serial = record("tanh-blend", tmp_path / "serial.h5", n_demos=12)
    assert on_ray.recorded == serial.recorded
    _assert_same_arrays(serial.path, on_ray.path)


TIMINGS = {"seconds", "wall_s", "run", "control_rate_hz"}  # wall times and paths differ between runs


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _close(a, b) -> bool:
    """``a == b``, floats up to the rounding of BLAS sums split by the thread count: rel. 1e-6, or abs. 5e-7
    for an error that is a difference of float32 values near 1 (four of their ulps, 1.2e-7 each)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-6, abs_tol=5e-7)
    return a == b and type(a) is type(b)


def test_reproduce_with_jobs_gives_the_results_of_a_serial_run(tmp_path):
    from cnmp_cli.config import compose_config
    from cnmp_cli.experiments import reproduce
    from cnmp_cli.train import train

    data = record("ur10-containers", tmp_path / "c.h5", n_demos=6, n_valid=1).path
    overrides = ["task=ur10-containers", f"task.dataset={data}", f"run_dir={tmp_path / 'runs'}"]
    overrides += ["trainer.steps=100", "trainer.val_every=50"]
    cfg, raw = compose_config(overrides)
    run = train(cfg, raw, overrides).run_dir
    for out, jobs in (("serial", 1), ("jobs", 2)):  # its test episodes, side by side or not
        reproduce(["ur10-containers"], tmp_path / out, quick=True, log=lambda *_: None, run=run, jobs=jobs)
    for results in ("results.json", "seed-0/results.json"):  # across seeds, and the seed's own
        serial, jobs = (
            json.loads((tmp_path / d / "ur10-containers" / results).read_text()) for d in ("serial", "jobs")
        )
        assert _without_timings(jobs) == _without_timings(serial)


@pytest.mark.slow
def test_reproduce_trains_the_seeds_side_by_side_with_the_results_of_a_serial_run(tanh_blend_seeds, tmp_path):
    from cnmp_cli.experiments import reproduce, waves

    # with jobs, the first seed records the data alone, then the other two train side by side
    assert waves(["tanh-blend"], [4, 5, 6], 2) == [
        [("tanh-blend", 4)],
        [("tanh-blend", 5), ("tanh-blend", 6)],
    ]
    reproduce(["tanh-blend"], tmp_path, quick=True, seed=4, seeds=3, log=lambda *_: None, jobs=2)
    summary = json.loads((tmp_path / "summary.json").read_text())["tanh-blend"]
    assert summary["side_by_side"] == 2 and summary["seeds"] == 3
    for results in ("results.json", "seed-4/results.json", "seed-5/results.json", "seed-6/results.json"):
        serial, jobs = (
            json.loads((d / "tanh-blend" / results).read_text()) for d in (tanh_blend_seeds, tmp_path)
        )
        assert _close(_without_timings(jobs), _without_timings(serial)), results
    seeds = [json.loads((tmp_path / "tanh-blend" / f"seed-{s}" / "results.json").read_text()) for s in "456"]
    assert len({json.dumps(s["training"]["lw-cnmp"]["best_val_mae"]) for s in seeds}) == 3  # three models


def test_a_training_through_submitit_gives_the_run_of_one_trained_here(tmp_path, obstacle_file):
    pytest.importorskip("submitit")
    from cnmp_cli.config import compose_config
    from cnmp_cli.parallel import submitted
    from cnmp_cli.run import Run
    from cnmp_cli.train import train

    runs = {}
    for where in ("here", "submitit-local"):
        overrides = ["task=obstacle2d", f"task.dataset={obstacle_file}", f"run_dir={tmp_path / where}"]
        overrides += ["trainer.steps=60", "trainer.val_every=20"]
        cfg, raw = compose_config(overrides)
        if where == "here":
            runs[where] = train(cfg, raw, overrides).run_dir
        else:
            runs[where] = submitted(train, (cfg, raw, overrides), where, tmp_path / "submitit").run_dir
    here, there = (
        [{k: v for k, v in row.items() if k != "elapsed_s"} for row in Run(runs[w]).metrics()] for w in runs
    )
    assert here == there and len(here) == 3
    assert list((tmp_path / "submitit").glob("*_result.pkl"))
