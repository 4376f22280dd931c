"""How much of §7.4's interpolation error the thesis's training settings leave to a guess.

The 8 training demos have h_o in {2, 6} only, so how the expert's trajectory bends in h_o between them is
not in the data: a model trained on them must guess it. For each of Table 7.1's interpolation settings
(h_o, h_w) this prints the worst joint's mean absolute error (degrees) of the expert's own trajectories at
(2, h_w) and (6, h_w), interpolated linearly in h_o (at each phase), against the expert at (h_o, h_w):
what a model that knew everything but that bend would miss. It also prints how far the expert at
(h_o, h_w) recorded from another seed is from the first (the expert is deterministic at a setting, so
that difference is 0 and the figure above is no noise floor).

    python -m studies.pick_place.ho_curvature [OUT_FOLDER]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import load_demos
from cnmp_cli.experiments.metrics import joint_errors_deg
from cnmp_cli.experiments.pick_place import INTERPOLATION
from cnmp_cli.model.linear import resample
from cnmp_cli.record import record
from cnmp_cli.tasks.pick_place import PickPlace

H_O_TRAINED = tuple(sorted({float(h_o) for h_o, _ in PickPlace.TRAIN_SETTINGS}))  # the thesis's: 2 and 6


def expert(folder: Path, name: str, settings: list[tuple[float, float]], seed: int) -> dict:
    """The scripted expert's demos at ``settings``, by setting."""
    path = folder / f"{name}.h5"
    task_args = {"test_settings": [list(s) for s in settings]}
    record("ur10-pick-place", path, 0, 0, seed=seed, task_args=task_args, n_test=len(settings))
    return {tuple(map(float, d.params)): d for d in load_demos(path).demos}


def worst(predicted: np.ndarray, demo) -> float:
    """Worst joint's mean absolute error (degrees) of joint angles (N, 6) at ``demo``'s phases."""
    return float(joint_errors_deg(predicted, demo.obs["joints"]).max())


def main(folder: Path) -> None:
    targets = [tuple(map(float, s)) for s in INTERPOLATION]
    ends = sorted({(h_o, h_w) for _, h_w in targets for h_o in H_O_TRAINED})
    truth, again = expert(folder, "targets", targets, 0), expert(folder, "targets-again", targets, 1)
    sides = expert(folder, "ends", ends, 0)
    for h_o, h_w in targets:
        demo = truth[(h_o, h_w)]
        low, high = (sides[(end, h_w)] for end in H_O_TRAINED)
        w = (h_o - H_O_TRAINED[0]) / (H_O_TRAINED[1] - H_O_TRAINED[0])
        line = (1 - w) * resample(low.phase(), low.obs["joints"], demo.phase()) + w * resample(
            high.phase(), high.obs["joints"], demo.phase()
        )
        other = resample(again[(h_o, h_w)].phase(), again[(h_o, h_w)].obs["joints"], demo.phase())
        print(
            f"({h_o:g}, {h_w:g}): the expert linear in h_o between ({H_O_TRAINED[0]:g}, {h_w:g}) and "
            f"({H_O_TRAINED[1]:g}, {h_w:g}) misses by "
            f"{worst(line, demo):.3f} deg (worst joint); the expert from another seed: "
            f"{worst(other, demo):.3f} deg"
        )


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
