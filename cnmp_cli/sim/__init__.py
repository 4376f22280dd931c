"""The PyBullet world and the robot tasks. ``pybullet`` is imported here without its build-time banner."""

import os
import sys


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
