"""``record``: generate a task's demonstrations into an HDF5 file, resumably."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import Demo, DemoWriter, load_demos
from cnmp_cli.errors import CnmpError, WorkerLost
from cnmp_cli.outputs import DEMOS, claim
from cnmp_cli.outputs import LEVER_UP as LEVER_UP_FILE
from cnmp_cli.parallel import check_backend, ordered, resolve_workers
from cnmp_cli.tasks import LEVER_UP, close_open_tasks, get_task, open_task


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


@dataclass(frozen=True)
class DemoJob:
    """One demo to make: the task (name and arguments), the demo's index and split, and the recording's
    settings; ``capture``: also return the frames of a GIF of it (simulated tasks)."""

    task: str
    task_args: tuple  # sorted (key, value) pairs
    index: int
    split: str
    n_train: int
    steps: int | None
    seed: int
    capture: bool = False
    n_valid: int = 0


@dataclass
class DemoResult:
    demo: Demo
    attempts: int  # expert runs for this demo, retries included
    frames: list | None = None


def make_demo(job: DemoJob) -> DemoResult:
    """Make one demo in this process (a worker or the recorder itself). It depends on ``(seed, index)``
    only, not on which demos this process made before, so any split of the jobs gives the same demos."""
    task = open_task(job.task, **dict(job.task_args))
    if job.capture:
        task.env.start_capture()
    before = task.attempts
    rng = np.random.default_rng([job.seed, job.index])
    demo = task.make_demo(
        job.index, job.split, rng, n_train=job.n_train, steps=job.steps, seed=job.seed, n_valid=job.n_valid
    )
    frames = None
    if job.capture:
        frames, task.env.frames = task.env.frames, None
    return DemoResult(demo, max(1, task.attempts - before), frames)


def _complete(out: Path, task, settings: dict, total: int) -> bool:
    """Whether ``out`` already holds all ``total`` demos of this recording (same channels and settings)."""
    if not out.exists():
        return False
    try:
        existing = load_demos(out)
    except CnmpError:
        return False  # the writer's own checks name what is wrong with it
    return existing.recorded_as(task.channels, settings) and len(existing.demos) == total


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
    workers: int | str = 1,
    backend: str = "loky",
    n_test: int = 0,
) -> RecordReport:
    """Record ``n_demos`` training, ``n_valid`` validation and ``n_test`` test demos of ``task_name`` into
    ``out``, each set under its mask (``/mask/train``, ``valid``, ``test``). Validation and test demos are
    drawn as the task draws held-out demos (each from its own index); training never reads the test ones.

    Demo ``i`` is drawn from a generator seeded by ``(seed, i)``, so an interrupted recording resumes
    where it stopped (same arguments, same file) and gives the file an uninterrupted run would.
    ``workers`` > 1 (or ``"auto"``: the cores) makes the demos in worker processes (``backend``: ``loky``
    local processes, ``ray`` a Ray cluster) while this process writes them in order: the file's arrays are
    those of a serial run. ``on_demo(done, total)`` is called after each demo; complete demos reach the disk
    at least every ``commit_every_s`` seconds (0: after every demo). ``render`` writes a GIF of the first
    demo recorded now (simulated tasks). ``lever-up`` (thesis ch. 3) simulates ``n_shapes`` random prisms
    instead. An existing ``out`` of another kind (not a demo file) is an error unless ``force``; then it
    is replaced once the arguments have been checked (lever-up: once its shapes are written).
    """
    if seed < 0:
        raise CnmpError(f"--seed {seed}: expected a seed >= 0")
    if n_test < 0:
        raise CnmpError(f"--n-test {n_test}: expected a number of test demos >= 0")
    workers = resolve_workers(workers)
    check_backend(backend)
    claim(Path(out), LEVER_UP_FILE if task_name == LEVER_UP else DEMOS, force)
    if task_name == LEVER_UP:
        return _record_lever_up(out, n_shapes, seed, on_demo, force, workers, backend, n_test)
    if n_demos is not None and n_demos < (0 if n_test else 1):
        raise CnmpError(f"--n-demos {n_demos}: expected at least 1 (0 only for a file of test demos)")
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
    total = n_demos + n_valid + n_test

    settings = {
        "name": task.name,
        "args": task.kwargs,
        "n_demos": n_demos,
        "n_valid": n_valid,
        "steps": steps,
        "seed": seed,
    } | ({"n_test": n_test} if n_test else {})  # files recorded without test demos keep their settings
    claim(Path(out), DEMOS, force, remove=True)
    if _complete(Path(out), task, settings, total):
        return RecordReport(Path(out), 0, 0, 0, 0.0)  # read only: a second reader takes no writer's lock
    return _write_demos(out, task, settings, total, render, on_demo, commit_every_s, workers, backend)


def _record_lever_up(out, n_shapes, seed, on_demo, force, workers, backend, n_test) -> RecordReport:
    """``record lever-up``: ``n_shapes`` random prisms levered up in one process (``cnmp_cli.leverup``)."""
    if workers > 1 or backend != "loky":
        raise CnmpError(f"--workers {workers}: lever-up records its shapes in one process")
    if n_test:
        raise CnmpError(f"--n-test {n_test}: lever-up splits its shapes itself (cnmp lever-up)")
    from cnmp_cli.leverup import record_lever_up

    path, seconds = record_lever_up(out, n_shapes, seed, on_demo, force)
    return RecordReport(path, n_shapes, n_shapes, n_shapes, seconds, unit="shapes")


def _write_demos(
    out, task, settings: dict, total, render, on_demo, commit_every_s, workers, backend
) -> RecordReport:
    """Makes the demos the file still lacks (in ``workers`` processes) and appends them in order, each
    under its split; the first one made now is rendered to ``render``."""
    n_demos, n_valid, steps, seed = (settings[k] for k in ("n_demos", "n_valid", "steps", "seed"))

    def split_of(index: int) -> str:
        return "train" if index < n_demos else "valid" if index < n_demos + n_valid else "test"

    task_key = tuple(sorted(task.kwargs.items()))
    start = time.perf_counter()
    rendered = None
    attempts = 0
    try:
        with DemoWriter(out, task.channels, settings, commit_every_s=commit_every_s) as writer:
            first = writer.count
            jobs = (
                DemoJob(
                    task.name,
                    task_key,
                    index,
                    split_of(index),
                    n_demos,
                    steps,
                    seed,
                    capture=render is not None and index == first,
                    n_valid=n_valid,
                )
                for index in range(first, total)
            )
            for index, result in enumerate(ordered(make_demo, jobs, workers, backend), start=first):
                writer.append(result.demo, split_of(index))
                attempts += result.attempts
                if result.frames is not None:
                    from cnmp_cli.sim.env import save_gif

                    save_gif(result.frames, render)
                    rendered = Path(render)
                if on_demo:
                    on_demo(index + 1, total)
    except WorkerLost as exc:
        raise WorkerLost(f"{exc}; {out} holds the complete demos; run the same command to resume") from None
    finally:
        close_open_tasks()  # those this process made demos with (one worker: this process)
    recorded = total - first
    return RecordReport(Path(out), recorded, attempts, recorded, time.perf_counter() - start, rendered)
