"""How far a ur10-visual model's plan moves with the camera image, against how far the expert's path moves.

For §7.3 test cases (``draw_case(0, i)``): the model conditioned on the scene's start and target, once
with the original scene's image and once with the moved scene's, and the largest shift of its planned x-y path
(cm); the same for the heuristic paths the expert follows in the two scenes; and each path's clearance to
the moved scene's walls (room units, negative inside a wall).

    python -m studies.visual.image_sensitivity RUN_DIR 19,21,22,24 [valid]

With ``valid``, the cases are drawn from ``VALID_STREAM`` (``draw_case(0, i, VALID_STREAM)``), the
validation cases of ``studies/visual/moved_validation.py``, instead of §7.3's test cases.
"""

from __future__ import annotations

import sys

import numpy as np

from cnmp_cli.experiments.report import TEST_SEED
from cnmp_cli.experiments.visual import VALID_STREAM, draw_case, moved_room
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.visual import Visual


def main(run: str, cases: list[int], stream: int = TEST_SEED) -> None:
    predictor = Predictor.load(run)
    task = Visual()
    phase = np.linspace(0.0, 1.0, 100)
    try:
        for i in cases:
            scene, move = draw_case(0, i, stream)
            moved = dict(scene, room=moved_room(scene["room"], move[1]))
            planned, expert = [], []
            for sc in (scene, moved):
                start = task.env.reset(sc, settle=True)
                target = Visual.path(sc)[-1]
                conditions = [
                    Observation(0.0, {c.name: np.asarray(start[c.name]) for c in predictor.spec.sm_channels}),
                    Observation(1.0, {"tcp": np.array([*target, float(start["tcp"][2])])}),
                ]
                planned.append(predictor.predict(conditions, t=phase, image=task.env.image).mean[:, :2])
                expert.append(Visual.path(sc))
            clearance = [
                round(geometry.room_clearance(Visual.to_room(xy), moved["room"]), 3)
                for xy in planned + expert[1:]
            ]
            plan_shift = 100 * np.abs(planned[1] - planned[0]).max()
            expert_shift = 100 * np.abs(expert[1] - expert[0]).max()
            print(
                f"case {i} move {move[1]:+.3f} m: planned path shift {plan_shift:.1f} cm, expert path shift "
                f"{expert_shift:.1f} cm; clearance to the moved walls: planned with the old image "
                f"{clearance[0]}, with the new image {clearance[1]}, expert {clearance[2]}"
            )
    finally:
        task.close()


if __name__ == "__main__":
    stream = VALID_STREAM if sys.argv[3:] == ["valid"] else TEST_SEED
    main(sys.argv[1], [int(c) for c in sys.argv[2].split(",")], stream)
