"""How high a §7.4 study's CNMP carries the object over the wall, against the expert, at the test settings.

For each training seed of ``cnmp reproduce ur10-pick-place --out OUT`` (its CNMP: the runs under
``seed-*/runs/cnmp*``, one ensemble) and §7.4's linear fit, conditioned on each ground-truth test demo's
start and gamma: the flange height (UR10 DH kinematics) where the expert's flange crosses the wall, less
the expert's there (cm; negative: lower than the expert, who carries the object's bottom 6 cm above it).

    python scripts/pick_place_clearance.py OUT/ur10-pick-place
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import load_demos
from cnmp_cli.predict import Ensemble, Observation
from cnmp_cli.run import Run
from cnmp_cli.sim.world import dh_forward_kinematics
from studies.pick_place.fit import linear_fit


def flange(joints: np.ndarray) -> np.ndarray:
    """Flange positions (N, 3) of joint trajectories (N, 6)."""
    return np.array([dh_forward_kinematics(q)[:3, 3] for q in joints])


def crossing_gap(joints: np.ndarray, truth: np.ndarray) -> float:
    """Flange height of ``joints`` (N, 6) less the ``truth``'s (N, 6) where the truth crosses the wall, cm."""
    path = flange(truth)
    middle = (path[:, 1].max() + path[:, 1].min()) / 2  # the wall stands between pick and place
    crossing = np.argmin(np.abs(path[:, 1] - middle))
    return 100 * float(flange(joints)[crossing, 2] - path[crossing, 2])


def main(study: str) -> None:
    folder = Path(study)
    data = load_demos(folder / "data/ur10-pick-place.h5")
    channels = data.sm_channels
    linear = linear_fit(data)
    models = {}
    for seed in sorted(folder.glob("seed-*")):
        runs = sorted(p for label in sorted((seed / "runs").glob("cnmp*")) for p in label.glob("*/*"))
        models[seed.name] = Ensemble([Run(r).best() for r in runs])
    print("| (h_o, h_w) | " + " | ".join(f"CNMP {s}" for s in models) + " | linear fit |")
    print("| --- |" + " --- |" * (len(models) + 1))
    for d in load_demos(folder / "data/ground-truth.h5").split("test"):
        gamma = np.asarray(d.params, dtype=np.float32)
        truth = d.obs["joints"]
        start = Observation(0.0, {c.name: d.obs[c.name][0] for c in channels})
        cells = []
        for model in models.values():
            joints = model.predict([start], d.phase(), params=gamma).channel("joints")[0]
            cells.append(crossing_gap(joints, truth))
        cells.append(crossing_gap(linear.predict(gamma, d.phase()), truth))
        print(f"| ({gamma[0]:g}, {gamma[1]:g}) | " + " | ".join(f"{c:+.1f} cm" for c in cells) + " |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
