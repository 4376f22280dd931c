"""Whether the carried object in a ur10-visual camera image moves the plan's end: the place target.

For validation cases of §7.3 (``draw_case(0, i, VALID_STREAM)``), in the moved scene: the model conditioned
on the start and the place target with the camera's image (the arm drawn at HOME and the object at its
start, as every demo's image saw them), and again with the same image but the object drawn where the
scripted expert's gripper holds it at the move (its TCP at phase ``MOVE_AT`` of its run in the moved
scene); for each, how far the planned end lies from the target it was given (cm), and the median over the
cases.

    python -m studies.visual.object_in_image RUN_DIR 0,1,2,3
"""

from __future__ import annotations

import sys

import numpy as np

from cnmp_cli.experiments.visual import MOVE_AT, VALID_STREAM, draw_case, moved_room
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.tasks.visual import Visual


def main(run: str, cases: list[int]) -> None:
    predictor = Predictor.load(run)
    task = Visual()
    phase = np.linspace(0.0, 1.0, 100)
    center = (np.mean(Visual.REGION_X), np.mean(Visual.REGION_Y))
    every: dict[str, list[float]] = {}
    try:
        for i in cases:
            scene, move = draw_case(0, i, VALID_STREAM)
            moved = dict(scene, room=moved_room(scene["room"], move[1]))
            tcp = task.run_expert(moved)[1].channel("tcp")  # (N, 3): the expert's run in the moved scene
            held = tcp[int(round(MOVE_AT * (len(tcp) - 1)))]
            env = task.env
            start = env.reset(moved, settle=True)
            path = Visual.path(moved)
            obj, orientation = env.layout.obj, env.world.pose(env.layout.obj)[1]
            images = {
                "at its start": env.image,
                "held at the move": env.world.top_down_image_staged(
                    Visual.IMAGE, center, 1.0, [(obj, held, orientation)]
                ),
            }
            conditions = [
                Observation(0.0, {c.name: np.asarray(start[c.name]) for c in predictor.spec.sm_channels}),
                Observation(1.0, {"tcp": np.array([*path[-1], float(start["tcp"][2])])}),
            ]
            ends = {
                where: 100
                * np.linalg.norm(predictor.predict(conditions, t=phase, image=image).mean[-1, :2] - path[-1])
                for where, image in images.items()
            }
            for where, cm in ends.items():
                every.setdefault(where, []).append(cm)
            print(
                f"case {i}: the planned end lies "
                + ", ".join(
                    f"{cm:.1f} cm from the target with the object drawn {where}" for where, cm in ends.items()
                )
            )
        print(
            f"median over the {len(cases)} cases: "
            + ", ".join(
                f"{np.median(cm):.1f} cm with the object drawn {where}" for where, cm in every.items()
            )
            + "; above 3 cm (the placement tolerance): "
            + ", ".join(f"{sum(c > 3.0 for c in cm)} {where}" for where, cm in every.items())
        )
    finally:
        task.close()


if __name__ == "__main__":
    main(sys.argv[1], [int(c) for c in sys.argv[2].split(",")])
