"""``record``: generate a task's demonstrations into an HDF5 file, resumably."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import DemoWriter
from cnmp_cli.data.tasks import get_task


def record(
    task_name: str,
    out: str | os.PathLike,
    n_demos: int | None = None,
    n_valid: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    task_args: dict | None = None,
    on_demo: Callable[[int, int], None] | None = None,
    commit_every_s: float = 1.0,
) -> Path:
    """Record ``n_demos`` training and ``n_valid`` validation demos of ``task_name`` into ``out``.

    Demo ``i`` is drawn from a generator seeded by ``(seed, i)``, so an interrupted recording resumes
    where it stopped (same arguments, same file) and gives the file an uninterrupted run would.
    ``on_demo(done, total)`` is called after each demo; complete demos reach the disk at least every
    ``commit_every_s`` seconds (0: after every demo).
    """
    task = get_task(task_name, **(task_args or {}))
    n_demos = task.default_n_demos if n_demos is None else n_demos
    n_valid = task.default_n_valid if n_valid is None else n_valid
    steps = task.default_steps if steps is None else steps
    total = n_demos + n_valid
    settings = {
        "name": task.name,
        "args": task.kwargs,
        "n_demos": n_demos,
        "n_valid": n_valid,
        "steps": steps,
        "seed": seed,
    }
    try:
        with DemoWriter(out, task.channels, settings, commit_every_s=commit_every_s) as writer:
            for index in range(writer.count, total):
                split = "train" if index < n_demos else "valid"
                rng = np.random.default_rng([seed, index])
                writer.append(task.make_demo(index, n_demos, steps, rng, split), split)
                if on_demo:
                    on_demo(index + 1, total)
    finally:
        task.close()
    return Path(out)
