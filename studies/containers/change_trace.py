"""§7.5: how soon after a mass change the loop's predicted final position turns to the heavy target.

    python -m studies.containers.change_trace RUN --episode 10 --after-lift 0.199 0.1 [--sensor-memory 3]

RUN: a ur10-containers run folder (e.g. a seed's ``runs/cnmp/ur10-containers/STAMP`` of ``cnmp reproduce
ur10-containers``). Runs test episode ``--episode`` of §7.5 with a mass change (its scene and added mass,
``containers_scene(E, True)``) once for each phase after lift-off given, the loop conditioned as the study
conditions it (``CONDITION_ON`` and ``LOOP_POLICY``, its memory as ``--sensor-memory`` says). Prints per
run: the phase of the change, the hand's y then, the first phase at which the predicted final position lies
within ``CLASSIFIED_WITHIN_M`` of the heavy target, and the outcome. Diagnostic only: the study's figures
come from ``cnmp reproduce``.
"""

import argparse
import dataclasses

import numpy as np

from cnmp_cli.execute import Perturbation, execute
from cnmp_cli.experiments.containers import CONDITION_ON, LOOP_POLICY, containers_scene, hand_xy, near_target
from cnmp_cli.predict import Predictor
from cnmp_cli.tasks.containers import Containers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--episode", type=int, default=10)
    parser.add_argument("--after-lift", type=float, nargs="+", default=None, help="default: the episode's")
    parser.add_argument("--sensor-memory", type=int, default=LOOP_POLICY.sensor_memory)
    args = parser.parse_args()
    predictor = Predictor.load(args.run)
    policy = dataclasses.replace(LOOP_POLICY, sensor_memory=args.sensor_memory)
    scene, (change,) = containers_scene(args.episode, True)
    heavy = Containers.TARGETS[(scene["shape"], "heavy")]
    print(
        f"episode {args.episode}: {scene['shape']} {scene['mass']:.3f} kg, +{change.value[0]} kg; "
        f"sensor_memory={args.sensor_memory}\n"
    )
    print(
        "| after lift-off | phase of the change | hand y then (m) | predicted heavy at phase | placed right |"
    )
    print("| --- | --- | --- | --- | --- |")
    for after in args.after_lift or [change.at]:
        perturbation = Perturbation(change.kind, change.value, after, after_lift=True)
        rollout = execute(
            None,
            "ur10-containers",
            perturbations=[perturbation],
            seed=args.episode,
            scene=scene,
            halt=policy,
            predictor=predictor,
            condition_on=CONDITION_ON,
        )
        placed = "yes" if rollout.outcome["success"] else "no"
        hit = rollout.perturbations[0].applied_at_tick
        if hit is None or hit >= len(rollout.phase):
            print(f"| {after:g} | not applied | | | {placed} |")
            continue
        near = near_target(hand_xy(rollout)[hit:], heavy)
        turned = f"{rollout.phase[hit + int(np.argmax(near))]:.3f}" if near.any() else "never"
        print(
            f"| {after:g} | {rollout.perturbations[0].applied_at_phase:.3f} | "
            f"{hand_xy(rollout, 'measured')[hit, 1]:.3f} | {turned} | {placed} |"
        )


if __name__ == "__main__":
    main()
