"""The PyBullet world and the robot tasks. ``pybullet`` is imported here without its build-time banner."""

import os
import sys
import time
from contextlib import contextmanager


def _import_pybullet_quietly():
    """Import pybullet with file descriptors 1 and 2 muted (its C code prints a banner on import)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
    return pybullet


pybullet = _import_pybullet_quietly()


@contextmanager
def physics_clock():
    """Time spent in ``pybullet.stepSimulation`` in this process while inside: yields a list whose one
    element is the running total in seconds."""
    total, step = [0.0], pybullet.stepSimulation

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return step(*args, **kwargs)
        finally:
            total[0] += time.perf_counter() - t0

    pybullet.stepSimulation = timed
    try:
        yield total
    finally:
        pybullet.stepSimulation = step
