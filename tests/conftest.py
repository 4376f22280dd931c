"""Shared fixtures: a recorded obstacle2d file and a small model trained on it (once per session)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cnmp_cli import compose_config, record, train

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def obstacle_file(tmp_path_factory) -> Path:
    return record("obstacle2d", tmp_path_factory.mktemp("data") / "obstacle2d.h5", seed=0).path


# the default model and optimizer, validated and checkpointed often
SMALL_TRAINING = ["trainer.val_every=250", "trainer.checkpoint_every=250"]


@pytest.fixture(scope="session")
def trained_run(obstacle_file, tmp_path_factory):
    """A seeded obstacle2d model good enough to pass through its conditions."""
    overrides = [
        f"task.dataset={obstacle_file}",
        f"run_dir={tmp_path_factory.mktemp('runs')}",
        # with the task's bend noise, 10 000 steps leave a demo start at most 1.8 cm off (seeds 0-2);
        # 20 000 up to 4.5 cm
        "trainer.steps=10000",
        "trainer.beta_nll=1.0",  # plain NLL at this budget leaves some demos' starts 3-12 cm off (seeds 0-2)
        *SMALL_TRAINING,
    ]
    cfg, raw = compose_config(overrides)
    return train(cfg, raw, overrides)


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
    out = tmp_path_factory.mktemp("tanh-blend-seeds")
    proc = run_cli("reproduce", "tanh-blend", "--quick", "--seeds", "3", "--seed", "4", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out
