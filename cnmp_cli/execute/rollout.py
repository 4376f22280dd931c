"""``Rollout``: what one closed-loop run did, tick by tick, and how it ended (saved as HDF5)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

import h5py
import numpy as np

from cnmp_cli.outputs import ROLLOUT, check_output, claim
from cnmp_cli.sim.env import Perturbation


@dataclass
class Rollout:
    """What one closed-loop run did, tick by tick, and how it ended."""

    # the per-tick arrays, in the order the loop records them and the HDF5 file holds them
    ARRAYS: ClassVar[tuple[str, ...]] = (
        "phase",
        "measured",
        "predicted",
        "predicted_std",
        "predicted_final",
        "halted",
        "expert",
        "expert_probs",
    )

    task: str
    phase: np.ndarray  # (N,) phase at each tick
    measured: np.ndarray  # (N, D) SM as sensed
    predicted: np.ndarray  # (N, D) mean at the tick's phase + dt (the setpoint's source)
    predicted_std: np.ndarray  # (N, D)
    predicted_final: np.ndarray  # (N, D) mean at phase 1, as estimated at each tick
    halted: np.ndarray  # (N,) bool
    perturbations: list[Perturbation]
    outcome: dict
    channels: list = field(default_factory=list)
    scene: dict = field(default_factory=dict)  # the scene the episode ran in
    expert: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # (N,) followed expert
    expert_probs: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (N, K); (N, 0): one expert

    def summary_rows(self) -> list[tuple[str, str]]:
        """(measure, value) pairs of how the run ended, as ``cnmp execute`` prints them."""
        o = self.outcome
        rows = [
            ("success", str(o["success"])),
            ("final placement error", f"{o['placement_error_m'] * 100:.1f} cm"),
            ("tracking error (motor dims, normalized)", f"{o['tracking_error']:.3f}"),
            ("total halt time", f"{o['halt_time_s']:.2f} s"),
            ("control rate", f"{o['control_rate_hz']:.0f} ticks/s"),
            ("ticks", str(o["ticks"])),
            ("perturbations", ", ".join(map(str, self.perturbations)) or "none"),
        ]
        keys = ("shape", "mass", "touched", "failure")
        return rows + [(k, str(v)) for k, v in o.items() if k in keys and v != ""]

    def save(self, path: str | Path, force: bool = False) -> Path:
        path = Path(path)
        check_output(path, (".h5", ".hdf5"), "--out")
        claim(path, ROLLOUT, force, remove=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as f:
            f.attrs["format"] = ROLLOUT
            g = f.create_group("rollout")
            for name in self.ARRAYS:
                g[name] = getattr(self, name)
            g.attrs["task"] = self.task
            g.attrs["channels"] = json.dumps([c.to_json() for c in self.channels])
            g.attrs["perturbations"] = json.dumps([asdict(pert) for pert in self.perturbations])
            g.attrs["outcome"] = json.dumps(self.outcome)
            g.attrs["scene"] = json.dumps(self.scene)
        return path
