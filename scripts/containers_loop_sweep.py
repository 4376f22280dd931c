"""§7.5's loop on validation episodes: conditioned each tick on the current sensors, or on every SM channel.

    python scripts/containers_loop_sweep.py RUN [RUN ...] [--episodes 20] [--jobs 2] > OUT.md

RUN: run folders of ``cnmp train task=ur10-containers trainer.seed=S`` on ``cnmp record ur10-containers``.
Each model runs ``--episodes`` episodes without and as many with a mass change, drawn as §7.5 draws its
test episodes but from ``containers_scene(VALID_EPISODES + i)``, disjoint from the test episodes
``0 .. n-1``, once with ``condition_on="sensors"`` and once with ``"all"``. Prints a markdown table: per
model and in total, the episodes placed at the right target and the mass-change episodes classified before
the change. No test episode enters.
"""

import argparse

from cnmp_cli.execute import Episode, evaluate
from cnmp_cli.experiments.containers import VALID_EPISODES, classified_before_change, containers_scene
from cnmp_cli.run import Run

VARIANTS = ("sensors", "all")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    n = args.episodes
    totals = {v: [0, 0, 0] for v in VARIANTS}
    rows = []
    for path in args.runs:
        run = Run(path)
        seed = run.config["trainer"]["seed"]
        predictor = run.best()
        for variant in VARIANTS:
            counts = []
            for change in (False, True):
                plan = [containers_scene(VALID_EPISODES + i, change) for i in range(n)]
                episodes = [Episode(s, VALID_EPISODES + i, perturbations=p) for i, (s, p) in enumerate(plan)]
                rollouts = evaluate(
                    predictor, "ur10-containers", episodes, condition_on=variant, jobs=args.jobs
                )
                counts.append(sum(bool(r.outcome["success"]) for r in rollouts))
                if change:
                    counts.append(
                        sum(
                            bool(classified_before_change(r, s))
                            for r, (s, _) in zip(rollouts, plan, strict=True)
                        )
                    )
            totals[variant] = [a + b for a, b in zip(totals[variant], counts, strict=True)]
            rows.append([f"training seed {seed}", variant, *(f"{c}/{n}" for c in counts)])
    for variant in VARIANTS:
        rows.append(
            ["all seeds", f"**{variant}**", *(f"**{c}/{n * len(args.runs)}**" for c in totals[variant])]
        )
    print(
        f"Validation episodes `containers_scene({VALID_EPISODES} + i)`, i < {n}, each without and with a "
        "mass change.\n"
    )
    print(
        "| model | condition_on | placed right, no change | placed right, mass change | classified before |"
    )
    print("| --- | --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
