"""Shared fixtures: a recorded obstacle2d file and a small model trained on it, made once per test session
(under pytest-xdist, once across its workers: the first to ask makes it, the others wait and read it)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from filelock import FileLock

from cnmp_cli import compose_config, record, train
from cnmp_cli.train import TrainResult

REPO = Path(__file__).resolve().parent.parent


def made_once(tmp_path_factory, name: str, make: Callable[[Path], None]) -> Path:
    """The folder ``name`` filled by ``make(folder)`` once per test session: under pytest-xdist, in the
    session's shared temporary root, behind a lock, so that each worker gets the same files."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        folder = tmp_path_factory.mktemp(name)
        make(folder)
        return folder
    folder = tmp_path_factory.getbasetemp().parent / name  # the root above every worker's basetemp
    with FileLock(str(folder) + ".lock"):
        done, failed = folder / ".made", folder / ".failed"
        if failed.exists():  # another worker's make raised: fail here too rather than make it again
            pytest.fail(f"{name}: {failed.read_text()}", pytrace=False)
        if not done.exists():
            folder.mkdir(exist_ok=True)
            try:
                make(folder)
            except BaseException as exc:
                failed.write_text(f"made by another worker, which failed: {exc!r}"[:2000])
                raise
            done.touch()
    return folder


@pytest.fixture(scope="session")
def obstacle_file(tmp_path_factory) -> Path:
    folder = made_once(tmp_path_factory, "data", lambda f: record("obstacle2d", f / "obstacle2d.h5", seed=0))
    return folder / "obstacle2d.h5"


# the default model and optimizer, validated and checkpointed often
SMALL_TRAINING = ["trainer.val_every=250", "trainer.checkpoint_every=250"]


@pytest.fixture(scope="session")
def trained_run(obstacle_file, tmp_path_factory) -> TrainResult:
    """A seeded obstacle2d model good enough to pass through its conditions (copy its folder before
    changing anything in it)."""

    def make(folder: Path) -> None:
        overrides = [
            f"task.dataset={obstacle_file}",
            f"run_dir={folder / 'runs'}",
            # with the task's bend noise, 10 000 steps leave a demo start at most 1.8 cm off (seeds 0-2);
            # 20 000 up to 4.5 cm
            "trainer.steps=10000",
            # plain NLL at this budget leaves some demos' starts 3-12 cm off (seeds 0-2)
            "trainer.beta_nll=1.0",
            *SMALL_TRAINING,
        ]
        cfg, raw = compose_config(overrides)
        (folder / "result.json").write_text(
            json.dumps(dataclasses.asdict(train(cfg, raw, overrides)), default=str)
        )

    fields = json.loads((made_once(tmp_path_factory, "trained", make) / "result.json").read_text())
    return TrainResult(**fields | {"run_dir": Path(fields["run_dir"])})


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run the real ``cnmp`` entry point in a subprocess."""
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "cnmp_cli.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd or REPO,
        env=env,
        timeout=timeout,
    )


@pytest.fixture(scope="session")
def tanh_blend_seeds(tmp_path_factory) -> Path:
    """``cnmp reproduce tanh-blend --quick --seeds 3 --seed 4``, serial: training seeds 4, 5 and 6 on the
    recording of seed 4 (its output folder; copy it before changing anything in it)."""

    def make(out: Path) -> None:
        proc = run_cli("reproduce", "tanh-blend", "--quick", "--seeds", "3", "--seed", "4", "--out", str(out))
        assert proc.returncode == 0, proc.stderr[-2000:]

    return made_once(tmp_path_factory, "tanh-blend-seeds", make)


# the files of the longest tests first, so that no worker is left alone with one of them at the end
# (test.sh runs xdist's --dist loadfile with --no-loadscope-reorder: files are handed out in this order)
LONGEST_FIRST = (
    "tests/experiments/test_reproduce_second_half.py",
    "tests/experiments/test_reproduce.py",
    "tests/test_execute.py",
    "tests/test_bench.py",
    "tests/test_misuse.py",
    "tests/test_train.py",
    "tests/test_packaging.py",
    "tests/test_parallel.py",
    "tests/test_experts.py",
    "tests/experiments/test_variants.py",
)


def pytest_collection_modifyitems(config, items) -> None:
    """Run the files of ``LONGEST_FIRST`` first, in that order, each file's items in their own order."""
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    order = {id(item): k for k, item in enumerate(items)}
    items.sort(key=lambda item: (rank.get(item.nodeid.split("::")[0], len(rank)), order[id(item)]))
