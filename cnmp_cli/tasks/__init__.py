"""The task registry: one entry per task, ``name -> module:Class``, resolved when the task is asked for, so
that a synthetic task never imports pybullet. Help texts and benchmark lists are read from it."""

from __future__ import annotations

import importlib
import json
from typing import TYPE_CHECKING

from cnmp_cli.errors import CnmpError

if TYPE_CHECKING:
    from cnmp_cli.tasks.base import Task

REGISTRY: dict[str, str] = {
    "obstacle2d": "cnmp_cli.tasks.synthetic:Obstacle2D",
    "tanh-blend": "cnmp_cli.tasks.synthetic:TanhBlend",
    "rooms": "cnmp_cli.tasks.synthetic:Rooms",
    "modes": "cnmp_cli.tasks.synthetic:Modes",
    "ur10-pick-place": "cnmp_cli.tasks.pick_place:PickPlace",
    "ur10-containers": "cnmp_cli.tasks.containers:Containers",
    "ur10-visual": "cnmp_cli.tasks.visual:Visual",
}
ROBOT_PREFIX = "ur10-"  # the simulated tasks, which ``execute`` runs
LEVER_UP = "lever-up"  # chapter 3's study: ``cnmp record lever-up`` simulates shapes, not demos


def task_names(simulated: bool | None = None) -> list[str]:
    """Every registered task (``simulated=True``: the ur10-* ones only), without importing any."""
    names = sorted(REGISTRY)
    if simulated is None:
        return names
    return [n for n in names if n.startswith(ROBOT_PREFIX) == simulated]


def __getattr__(name: str):
    if name == "Task":  # the base class, loaded on first use (it needs numpy and h5py)
        from cnmp_cli.tasks.base import Task

        return Task
    raise AttributeError(f"module 'cnmp_cli.tasks' has no attribute {name!r}")


def task_class(name: str) -> type[Task]:
    """The class of task ``name`` (its module is imported now)."""
    if name not in REGISTRY:
        raise CnmpError(f"unknown task {name!r}, expected one of {', '.join(task_names())}")
    module, _, cls = REGISTRY[name].partition(":")
    return getattr(importlib.import_module(module), cls)


def get_task(name: str, **kwargs) -> Task:
    """The registered task ``name``, built with the generator arguments ``kwargs``."""
    return task_class(name)(**kwargs)


_OPEN: dict = {}  # this process's tasks kept open between jobs, by (name, arguments as JSON)


def open_task(name: str, **kwargs) -> Task:
    """``get_task``, kept open in this process (a worker's simulator is built once for all its jobs) until
    ``close_open_tasks``."""
    key = (name, json.dumps(kwargs, sort_keys=True, default=str))
    if key not in _OPEN:
        _OPEN[key] = get_task(name, **kwargs)
    return _OPEN[key]


def close_open_tasks() -> None:
    """Close the tasks ``open_task`` kept in this process (and their simulators)."""
    while _OPEN:
        _OPEN.popitem()[1].close()


__all__ = [
    "LEVER_UP",
    "REGISTRY",
    "Task",
    "close_open_tasks",
    "get_task",
    "open_task",
    "task_class",
    "task_names",
]
