"""Profile the recording of the robot tasks' demos: the top entries of cProfile by own time, and, without
the profiler, the share of a demo's time spent in ``pybullet.stepSimulation``.

    .venv/bin/python -m studies.measurements.profile_recording [--demos 8] [--top 12] [TASK ...]

Each task makes one demo first (it builds the simulated world), then the measured ones; the physics time is
``cnmp_cli.sim.physics_clock``'s, as in ``cnmp bench sim``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import numpy as np

from cnmp_cli.sim import physics_clock
from cnmp_cli.tasks import get_task

TASKS = ["ur10-pick-place", "ur10-containers", "ur10-visual"]


def make(task, indices) -> None:
    for i in indices:
        task.make_demo(i, "train", np.random.default_rng([0, i]), n_train=100, steps=None, seed=0)


def physics_share(task, indices) -> tuple[float, float]:
    """(demos/s, percent of the time in stepSimulation) over ``indices``, unprofiled."""
    with physics_clock() as total:
        t0 = time.perf_counter()
        make(task, indices)
        seconds = time.perf_counter() - t0
    return len(indices) / seconds, 100 * total[0] / seconds


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("tasks", nargs="*", default=TASKS)
    parser.add_argument("--demos", type=int, default=8)
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args()
    for name in args.tasks:
        task = get_task(name)
        make(task, [0])
        rate, share = physics_share(task, range(1, args.demos + 1))
        profile = cProfile.Profile()
        profile.enable()
        make(task, range(args.demos + 1, 2 * args.demos + 1))
        profile.disable()
        text = io.StringIO()
        pstats.Stats(profile, stream=text).sort_stats("tottime").print_stats(args.top)
        lines = [line for line in text.getvalue().splitlines() if line.strip()]
        print(f"## {name}: {rate:.2f} demos/s, {share:.1f} % of the time in stepSimulation (unprofiled)")
        print("\n".join(lines[1:]))
        print()
        task.close()


if __name__ == "__main__":
    main()
