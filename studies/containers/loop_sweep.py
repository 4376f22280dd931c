"""§7.5's loop on validation episodes: conditioned on the sensors or every SM channel, with a sensor memory.

    python -m studies.containers.loop_sweep RUN [RUN ...] [--episodes 20] [--jobs 2] [--variants V ..] > OUT

RUN: run folders of ``cnmp train task=ur10-containers trainer.seed=S`` on ``cnmp record ur10-containers``.
Each model runs ``--episodes`` episodes without and as many with a mass change, drawn as §7.5 draws its
test episodes but from ``containers_scene(VALID_EPISODES + i)``, disjoint from the test episodes
``0 .. n-1``, once per variant: ``CONDITION_ON:MEMORY``, the loop's ``condition_on`` and its
``LoopPolicy.sensor_memory`` (default: ``sensors`` and ``all`` with the policy's memory). Prints a markdown
table: per model and in total, the episodes placed at the right target and the mass-change episodes
classified before the change. No test episode enters.
"""

import argparse

from cnmp_cli.execute import Episode, LoopPolicy, evaluate
from cnmp_cli.experiments.containers import VALID_EPISODES, classified_before_change, containers_scene
from cnmp_cli.predict import Predictor
from cnmp_cli.run import Run

DEFAULT_MEMORY = LoopPolicy().sensor_memory


def variant(text: str) -> tuple[str, int]:
    """``CONDITION_ON:MEMORY`` -> (condition_on, sensor_memory)."""
    condition_on, _, memory = text.partition(":")
    if condition_on not in ("sensors", "all") or not memory.isdigit():
        raise argparse.ArgumentTypeError(f"{text}: expected sensors:N or all:N, N >= 0 past readings")
    return condition_on, int(memory)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--variants", nargs="+", type=variant, default=[("sensors", DEFAULT_MEMORY), ("all", DEFAULT_MEMORY)]
    )
    args = parser.parse_args()
    n = args.episodes
    totals = {v: [0, 0, 0] for v in args.variants}
    rows = []
    for path in args.runs:
        run = Run(path)
        seed = run.config["trainer"]["seed"]
        predictor = Predictor.load(run.path)
        for condition_on, memory in args.variants:
            halt = LoopPolicy(sensor_memory=memory)
            counts = []
            for change in (False, True):
                plan = [containers_scene(VALID_EPISODES + i, change) for i in range(n)]
                episodes = [Episode(s, VALID_EPISODES + i, perturbations=p) for i, (s, p) in enumerate(plan)]
                rollouts = evaluate(
                    predictor, "ur10-containers", episodes, halt, condition_on=condition_on, jobs=args.jobs
                )
                counts.append(sum(bool(r.outcome["success"]) for r in rollouts))
                if change:
                    counts.append(
                        sum(
                            bool(classified_before_change(r, s))
                            for r, (s, _) in zip(rollouts, plan, strict=True)
                        )
                    )
            key = (condition_on, memory)
            totals[key] = [a + b for a, b in zip(totals[key], counts, strict=True)]
            rows.append([f"training seed {seed}", f"{condition_on}:{memory}", *(f"{c}/{n}" for c in counts)])
    for (condition_on, memory), total in totals.items():
        rows.append(
            ["all seeds", f"**{condition_on}:{memory}**", *(f"**{c}/{n * len(args.runs)}**" for c in total)]
        )
    print(
        f"Validation episodes `containers_scene({VALID_EPISODES} + i)`, i < {n}, each without and with a "
        "mass change.\n"
    )
    print(
        "| model | condition_on:sensor_memory | placed right, no change | placed right, mass change "
        "| classified before |"
    )
    print("| --- | --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
