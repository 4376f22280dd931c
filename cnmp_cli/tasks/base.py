"""The task interface: a task knows its channels and makes one demonstration from a seeded generator."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from cnmp_cli.data.format import Channel, Demo
from cnmp_cli.errors import CnmpError


def _check_argument(task: str, key: str, value, default) -> None:
    """A generator argument of the same type as its default: a finite number, a bool, a list of pairs."""
    where = f"--arg {key}={value!r}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise CnmpError(f"{where}: task {task} expects true or false")
    elif isinstance(default, int | float):
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise CnmpError(f"{where}: task {task} expects a finite number")
        if isinstance(default, int) and (value != int(value) or value < 1):
            raise CnmpError(f"{where}: task {task} expects a whole number >= 1")
    elif isinstance(default, list):
        pairs = (
            isinstance(value, list)
            and value
            and all(isinstance(v, list) and len(v) == len(default[0]) for v in value)
        )
        numbers = pairs and all(isinstance(x, int | float) and np.isfinite(x) for v in value for x in v)
        if not numbers:
            shape = ", ".join(["number"] * len(default[0]))
            raise CnmpError(f"{where}: task {task} expects a non-empty list of [{shape}]")


class Task:
    """A demonstration generator. Subclasses set the class attributes and implement ``make_demo``.

    Every demo carries the scene it was drawn in (``Demo.scene``, a JSON-able dict stored with it), so that
    an evaluation reads the scene back instead of replaying the generator.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    channels: ClassVar[list[Channel]]
    default_n_demos: ClassVar[int]
    default_n_valid: ClassVar[int]
    default_steps: ClassVar[int | None]  # None: the generator sets each demo's length itself
    simulated: ClassVar[bool] = False  # a PyBullet task: execute runs it, --render draws it

    def __init__(self, **kwargs) -> None:
        defaults = self.arguments()
        unknown = set(kwargs) - set(defaults)
        if unknown:
            raise CnmpError(
                f"task {self.name}: unknown argument {sorted(unknown)[0]!r}, "
                f"expected one of {', '.join(defaults) or 'none'}"
            )
        settings_like = next((d for d in defaults.values() if isinstance(d, list) and d), [])
        for key, value in kwargs.items():  # an empty list of settings by default is checked like the others
            default = defaults[key]
            _check_argument(self.name, key, value, settings_like if default == [] else default)
        self.kwargs = kwargs  # as given (the recording's settings store them)
        self.attempts = 0  # expert runs, retries included
        self.successes = 0  # expert runs that achieved the task

    @classmethod
    def arguments(cls) -> dict:
        """The generator's keyword arguments and their defaults."""
        return {}

    def arg(self, key: str):
        """Generator argument ``key``, as given or its default."""
        return self.kwargs.get(key, self.arguments()[key])

    def make_demo(
        self,
        index: int,
        split: str,
        rng: np.random.Generator,
        *,
        n_train: int,
        steps: int | None,
        seed: int,
        n_valid: int = 0,
    ) -> Demo:
        """Demo number ``index`` of the recording with ``seed``: ``n_train`` training demos first, then
        ``n_valid`` validation demos, then the test ones (``split`` names the demo's)."""
        raise NotImplementedError

    def draw(self, ax, scene: dict | None = None) -> None:
        """Draw the task's scene (obstacles, room) on an x-y axis; nothing by default."""

    def close(self) -> None:
        """Release whatever the generator holds (a simulator); nothing by default."""
