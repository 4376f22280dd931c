"""``record``: generate a task's demonstrations into an HDF5 file, resumably."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import DemoWriter
from cnmp_cli.errors import CnmpError
from cnmp_cli.outputs import DEMOS, claim
from cnmp_cli.outputs import LEVER_UP as LEVER_UP_FILE
from cnmp_cli.tasks import LEVER_UP, get_task


@dataclass
class RecordReport:
    """What a recording did: the file, demos written now, expert attempts and successes, wall time."""

    path: Path
    recorded: int
    attempts: int
    successes: int
    seconds: float
    render: Path | None = None
    unit: str = "demos"  # what was recorded (lever-up: shapes)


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
    render: str | os.PathLike | None = None,
    n_shapes: int = 100,
    force: bool = False,
) -> RecordReport:
    """Record ``n_demos`` training and ``n_valid`` validation demos of ``task_name`` into ``out``.

    Demo ``i`` is drawn from a generator seeded by ``(seed, i)``, so an interrupted recording resumes
    where it stopped (same arguments, same file) and gives the file an uninterrupted run would.
    ``on_demo(done, total)`` is called after each demo; complete demos reach the disk at least every
    ``commit_every_s`` seconds (0: after every demo). ``render`` writes a GIF of the first demo recorded
    now (simulated tasks). ``lever-up`` (thesis ch. 3) simulates ``n_shapes`` random prisms instead. An
    existing ``out`` of another kind (not a demo file) is an error unless ``force``.
    """
    if seed < 0:
        raise CnmpError(f"--seed {seed}: expected a seed >= 0")
    claim(Path(out), LEVER_UP_FILE if task_name == LEVER_UP else DEMOS, force)
    if task_name == LEVER_UP:
        from cnmp_cli.leverup import record_lever_up

        path, seconds = record_lever_up(out, n_shapes, seed, on_demo)
        return RecordReport(path, n_shapes, n_shapes, n_shapes, seconds, unit="shapes")
    if n_demos is not None and n_demos < 1:
        raise CnmpError(f"--n-demos {n_demos}: expected at least 1")
    if steps is not None and steps < 2:
        raise CnmpError(f"--steps {steps}: expected at least 2")
    task = get_task(task_name, **(task_args or {}))
    if render is not None and not task.simulated:
        raise CnmpError(f"--render {render}: task {task.name} is not simulated; --render draws ur10-* tasks")
    n_demos = task.default_n_demos if n_demos is None else n_demos
    n_valid = task.default_n_valid if n_valid is None else n_valid
    if steps is not None and task.default_steps is None:
        raise CnmpError(f"--steps {steps}: task {task.name} sets the length of its demos itself (30 Hz)")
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
    start = time.perf_counter()
    rendered = None
    try:
        with DemoWriter(out, task.channels, settings, commit_every_s=commit_every_s) as writer:
            first = writer.count
            if render is not None and first < total:
                task.env.start_capture()
            for index in range(first, total):
                split = "train" if index < n_demos else "valid"
                rng = np.random.default_rng([seed, index])
                demo = task.make_demo(index, split, rng, n_train=n_demos, steps=steps, seed=seed)
                writer.append(demo, split)
                if render is not None and index == first:
                    task.env.save_capture(render)
                    rendered = Path(render)
                if on_demo:
                    on_demo(index + 1, total)
    finally:
        task.close()
    recorded = total - first
    attempts = task.attempts or recorded  # a synthetic generator never fails
    successes = task.successes or recorded
    return RecordReport(Path(out), recorded, attempts, successes, time.perf_counter() - start, rendered)
