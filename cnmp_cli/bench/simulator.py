"""``cnmp bench sim``: physics steps/s, demos recorded/s at 1 and N workers, and test episodes with
``--jobs`` against serial."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from cnmp_cli.bench.figure import Figure
from cnmp_cli.bench.training import _recorded, _train_run


# --- simulator -------------------------------------------------------------------------------------------
def steps_per_second(controlled: bool, n: int = 4800) -> float:
    """Physics steps/s of the UR10 world, bare or under PD control with an object on the table."""
    from cnmp_cli.sim.world import HOME, World

    w = World()
    try:
        if controlled:
            w.add_box((0.05, 0.05, 0.08), 1.0, (0.7, 0.1, 0.04))
        t0 = time.perf_counter()
        for i in range(n):
            if controlled:
                w.command(HOME + 0.3 * np.sin(i / 240))
            w.step()
        return n / (time.perf_counter() - t0)
    finally:
        w.close()


def physics_share(task: str, n_demos: int, seed: int = 0) -> float:
    """Percent of the time of ``n_demos`` demos of ``task`` (made in this process, after one that builds
    the simulated world) spent in ``stepSimulation``."""
    from cnmp_cli.record import DemoJob, make_demo
    from cnmp_cli.sim import physics_clock
    from cnmp_cli.tasks import close_open_tasks

    def job(i: int) -> DemoJob:
        return DemoJob(task, (), i, "train", n_demos + 1, None, seed)

    try:
        make_demo(job(0))
        with physics_clock() as physics:
            t0 = time.perf_counter()
            for i in range(1, n_demos + 1):
                make_demo(job(i))
            seconds = time.perf_counter() - t0
    finally:
        close_open_tasks()
    return 100 * physics[0] / seconds


def _stop_workers() -> None:
    """Shut the local worker processes down, so that the next parallel run starts them as a command does."""
    from joblib.externals.loky import get_reusable_executor

    get_reusable_executor().shutdown(wait=True)


SIM_TASKS = ("ur10-pick-place", "ur10-containers", "ur10-visual")


def bench_sim(repeats: int = 3, quick: bool = False) -> tuple[list[Figure], dict]:
    """Physics steps/s; per robot task demos/s at 1 worker (with the share of its time in
    ``stepSimulation``) and at as many workers as cores (against 1 worker); the wall time of evaluating an
    experiment's test episodes with ``--jobs`` against serial."""
    from cnmp_cli.parallel import cores
    from cnmp_cli.record import record

    n = 480 if quick else 4800
    figures = [
        Figure(
            "physics steps/s, arm only",
            "steps/s",
            [steps_per_second(False, n) for _ in range(repeats)],
            higher_is_better=True,
        ),
        Figure(
            "physics steps/s, PD control + object",
            "steps/s",
            [steps_per_second(True, n) for _ in range(repeats)],
            higher_is_better=True,
        ),
    ]
    workers, n_demos = max(2, cores()), 2 if quick else 24
    for task in SIM_TASKS[:1] if quick else SIM_TASKS:  # --quick: a smoke run of one task
        rates = {"serial": [], "parallel": [], "serial steady": [], "parallel steady": []}
        share, attempts, successes = [], 0, 0
        for r in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                for kind, n_workers in (("serial", 1), ("parallel", workers)):
                    arrivals: list[float] = []
                    report = record(
                        task,
                        Path(tmp) / f"{kind}.h5",
                        n_demos=n_demos,
                        n_valid=0,
                        seed=r,
                        workers=n_workers,
                        on_demo=lambda done, total, arrivals=arrivals: arrivals.append(time.perf_counter()),
                    )
                    rates[kind].append(report.recorded / report.seconds)
                    if len(arrivals) > 1:  # after the first demo: without start-up
                        rates[f"{kind} steady"].append((len(arrivals) - 1) / (arrivals[-1] - arrivals[0]))
                    if kind == "serial":
                        attempts += report.attempts
                        successes += report.successes
            _stop_workers()
            share.append(physics_share(task, max(1, n_demos // 2), seed=r))
        figures += [
            Figure(
                f"{task} demos/s, 1 worker",
                "demos/s",
                rates["serial"],
                higher_is_better=True,
                note=f"{n_demos} demos, the command's wall time; expert success before retries "
                f"{successes}/{attempts}",
            ),
            Figure(
                f"{task} demos/s, {workers} workers",
                "demos/s",
                rates["parallel"],
                baseline="1 worker",
                baseline_values=rates["serial"],
                higher_is_better=True,
                note="the command's wall time, worker start-up included",
            ),
        ]
        if rates["parallel steady"]:
            figures.append(
                Figure(
                    f"{task} demos/s, {workers} workers, after the first demo",
                    "demos/s",
                    rates["parallel steady"],
                    baseline="1 worker, after the first demo",
                    baseline_values=rates["serial steady"],
                    higher_is_better=True,
                    note="from the first demo written to the last: without start-up",
                )
            )
        figures.append(
            Figure(
                f"{task} share of a demo's time in stepSimulation",
                "%",
                share,
                higher_is_better=True,
                note=f"{max(1, n_demos // 2)} demos after one that builds the world",
            )
        )
    figures.append(_bench_episodes(repeats, quick, workers))
    return figures, {}


def _bench_episodes(repeats: int, quick: bool, jobs: int) -> Figure:
    """Wall time of ``cnmp reproduce ur10-containers --run RUN`` (its test episodes, with a model trained
    here on a small recording) with ``--jobs`` against serial."""
    from cnmp_cli.experiments import reproduce

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = _recorded(root, 4 if quick else 24, "ur10-containers").path
        run = _train_run(data, "ur10-containers", root / "run", 100 if quick else 1500)
        times = {1: [], jobs: []}
        for r in range(repeats):
            for j in (1, jobs):
                t0 = time.perf_counter()
                reproduce(
                    ["ur10-containers"], root / f"rep{r}-{j}", quick, log=lambda *_: None, run=run, jobs=j
                )
                times[j].append(time.perf_counter() - t0)
                _stop_workers()
    return Figure(
        f"reproduce ur10-containers --run, --jobs {jobs}",
        "s",
        times[jobs],
        baseline="serial",
        baseline_values=times[1],
        note=f"{4 if quick else 40} test episodes, worker start-up included",
    )
