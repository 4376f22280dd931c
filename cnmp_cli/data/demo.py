"""One demonstration in memory, with no file involved: its channels (``Channel``, their roles and
``offsets`` in the SM vector) and its arrays (``Demo``). ``cnmp_cli.data.format`` stores them in HDF5."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from cnmp_cli.data.files import check_name
from cnmp_cli.errors import CnmpError

Role = Literal["motor", "sensor", "image", "param"]
ROLES = ("motor", "sensor", "image", "param")
SM_ROLES = ("motor", "sensor")


@dataclass(frozen=True)
class Channel:
    """One named block of a demonstration: ``dim`` values per sample (images: ``shape`` = (H, W[, C]))."""

    name: str
    dim: int
    role: Role
    shape: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        check_name(self.name, "channel")  # it names obs/<channel>, a column, a video's folder

    def to_json(self) -> dict:
        out = {"name": self.name, "dim": self.dim, "role": self.role}
        if self.shape is not None:
            out["shape"] = list(self.shape)
        return out

    @staticmethod
    def from_json(item: dict, where: str) -> Channel:
        try:
            name, dim, role = item["name"], item["dim"], str(item["role"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CnmpError(f"{where}: each channel needs name, dim and role, got {item!r}") from exc
        if type(dim) is not int:
            raise CnmpError(f"{where}: channel {name!r} has dim {dim!r}, expected a whole number >= 1")
        check_name(name, f"{where}: channel")
        if role not in ROLES:
            raise CnmpError(
                f"{where}: channel {name!r} has role {role!r}, expected one of {', '.join(ROLES)}"
            )
        if dim < 1:
            raise CnmpError(f"{where}: channel {name!r} has dim {dim}, expected >= 1")
        shape = item.get("shape")
        if shape is not None:
            whole = isinstance(shape, list) and all(type(s) is int for s in shape)
            shape = tuple(shape) if whole else ()
            if not shape or min(shape) < 1 or int(np.prod(shape)) != dim:
                raise CnmpError(
                    f"{where}: channel {name!r} has shape {item['shape']!r}, expected a list of sizes "
                    f"whose product is its dim {dim}"
                )
        return Channel(name, dim, role, shape or None)  # type: ignore[arg-type]


def offsets(channels: list[Channel]) -> np.ndarray:
    """Where each channel starts in the concatenated SM vector: (n_channels + 1,), the last is the total."""
    return np.cumsum([0] + [c.dim for c in channels])


@dataclass
class Demo:
    """One demonstration.

    ``t`` (N,) seconds; ``obs[name]`` (N, dim) float32 or (N, H, W[, C]) uint8; ``params`` (P,);
    ``actions`` (N, A); ``scene`` the scene it was drawn in (JSON-able: a room, a setting, a container).
    """

    name: str
    t: np.ndarray
    obs: dict[str, np.ndarray]
    params: np.ndarray | None = None
    actions: np.ndarray | None = None
    scene: dict = field(default_factory=dict)

    @property
    def num_samples(self) -> int:
        return len(self.t)

    def index_at(self, fraction: float) -> int:
        """The sample nearest to ``fraction`` in [0, 1] of the demo's length (float64, half to even)."""
        return sample_index(fraction, self.num_samples)

    def phase(self) -> np.ndarray:
        """Time scaled to [0, 1] (the thesis's time invariance), (N,)."""
        return (self.t - self.t[0]) / (self.t[-1] - self.t[0])

    def sm(self, channels: list[Channel]) -> np.ndarray:
        """The sensorimotor values of ``channels`` side by side, (N, sum of dims) float32."""
        return np.concatenate([self.obs[c.name].reshape(self.num_samples, -1) for c in channels], axis=1)


def sample_index(fraction: float, length: int) -> int:
    """The sample nearest to ``fraction`` in [0, 1] of ``length`` samples: what val_mae and ``cnmp predict
    --split`` condition on."""
    return round(float(fraction) * (length - 1))
