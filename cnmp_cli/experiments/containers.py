"""§7.5: sorting containers by sensed shape and weight, and a mid-carry mass change."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cnmp_cli.data.format import offsets as channel_offsets
from cnmp_cli.execute import Episode, LoopPolicy, Perturbation
from cnmp_cli.experiments.report import Context, experiment, pyplot, quick_steps
from cnmp_cli.experiments.stats import Count
from cnmp_cli.predict import Predictor
from cnmp_cli.sim.env import LIFT_M
from cnmp_cli.tasks.containers import Containers


def containers_scene(seed: int, mass_change: bool) -> tuple[dict, list]:
    """§7.5 test episode ``seed``: scene arguments and perturbations.

    Without a mass change: a cube or cylinder, light or heavy, a mass within the category's range. With one:
    a light container that gets the mass that makes it heavy (the thesis's marbles) a random phase of
    ``CHANGE_AFTER_LIFT`` after the episode's own lift-off (the object off the table in the hand); it must
    then be placed at the heavy target."""
    rng = np.random.default_rng(10_000 + seed)
    shape = ("cube", "cylinder")[int(rng.integers(2))]
    light, heavy = Containers.WEIGHTS["light"], Containers.WEIGHTS["heavy"]
    if not mass_change:
        weights = Containers.WEIGHTS[("light", "heavy")[int(rng.integers(2))]]
        return {"shape": shape, "mass": float(rng.uniform(min(weights), max(weights)))}, []
    mass = float(rng.uniform(min(light), max(light)))
    added = float(rng.uniform(min(heavy), max(heavy))) - mass
    at = round(float(rng.uniform(*CHANGE_AFTER_LIFT)), 3)
    return {"shape": shape, "mass": mass}, [Perturbation("mass", [round(added, 2)], at, after_lift=True)]


CHANGE_AFTER_LIFT = (0.02, 0.2)  # phases after lift-off at which the mass is added (uniform)
VALID_EPISODES = 500  # validation episodes are containers_scene(500 + i), the test episodes 0 .. n-1
# The thesis's loop (Figure 6.2: the current SM, motor and sensor channels, conditions each tick): after the
# release the hand's position keeps the target that the empty hand's sensors no longer tell. Chosen over
# the current sensors only on validation episodes (studies/containers/loop_sweep.py, docs/sweeps/).
CONDITION_ON = "all"
# The loop's sensor memory: one past reading beside the current one, not the policy's three. With three, a
# mass added late in the carry was outvoted by the remembered light readings in a test episode
# (studies/containers/change_trace.py); the sweep that followed chose one on validation episodes only
# (studies/containers/loop_sweep.py --variants all:3 all:1 all:0, docs/sweeps/containers-loop.md).
LOOP_POLICY = LoopPolicy(sensor_memory=1)
CLASSIFIED_WITHIN_M = 0.05  # a predicted final position this close to the right target classifies it


def hand_xy(rollout, which: str = "predicted_final") -> np.ndarray:
    """(N, 2): the hand's (x, y) at each of the rollout's N ticks, from its ``which`` array: "measured", or
    "predicted_final" (the final position as the loop predicted it then)."""
    k = [c.name for c in rollout.channels].index("tcp")
    start = channel_offsets(rollout.channels)[k]
    return getattr(rollout, which)[:, start : start + 2]


def near_target(final: np.ndarray, target) -> np.ndarray:
    """(...,) bool: whether predicted final positions (..., 2) lie within ``CLASSIFIED_WITHIN_M`` of
    ``target`` (2,)."""
    return np.linalg.norm(final - np.asarray(target), axis=-1) < CLASSIFIED_WITHIN_M


def classified_before_change(rollout, scene: dict) -> bool | None:
    """Whether, at the last tick before the mass change, the predicted final position lay within
    ``CLASSIFIED_WITHIN_M`` of the target of the container as it was (None: the change never came)."""
    hit = rollout.perturbations[0].applied_at_tick
    if hit is None or hit == 0:
        return None
    target = Containers.TARGETS[(scene["shape"], Containers.category(scene["mass"]))]
    return bool(near_target(hand_xy(rollout)[hit - 1], target))


@dataclass
class ContainerRuns:
    """What the test episodes gave, in the order they ran (without a mass change, then with one)."""

    wins: dict[bool, int] = field(default_factory=lambda: {False: 0, True: 0})  # successes per mass_change
    rows: list[list] = field(default_factory=list)  # the report's table, one row per episode
    examples: list[tuple] = field(default_factory=list)  # (scene, perturbations, rollout) per mass change
    classified: list[bool] = field(default_factory=list)  # per mass change: classified before it
    changes: list[dict] = field(default_factory=list)  # per mass change: seed, lift and applied phases
    episodes: list[dict] = field(default_factory=list)  # what the table shows, per episode


@experiment(
    "ur10-containers",
    "§7.5",
    "§7.5 Containers: sorting by sensed shape and weight, and a mid-carry mass change",
)
def _containers(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record("ur10-containers")
    predictor = ctx.train(demos, quick_steps(ctx, 1500))
    n = 2 if ctx.quick else 20
    tests = _run_test_episodes(ctx, predictor, n)
    fig = _mass_change_figure(plt, *tests.examples[0])
    n_train = len(demos.split("train"))
    _write_report(ctx, n_train, n, tests, fig)
    _write_results(ctx, n_train, n, tests)
    ctx.compare(
        "success without / with mid-carry mass change",
        (Count(tests.wins[False], n), Count(tests.wins[True], n)),
        "placed at the heavy target in the shown run",
        {"ProMP": "n/a (no sensor conditioning in the loop)"},
    )
    ctx.compare(
        "mass-change runs predicting the right target before the change",
        Count(sum(tests.classified), n),
        "the predicted position is the light target before, the heavy after (Figure 7.13)",
    )


def _run_test_episodes(ctx: Context, predictor: Predictor, n: int) -> ContainerRuns:
    """Run ``n`` test episodes without and ``n`` with a mass change in the closed loop; what they gave."""
    tests = ContainerRuns()
    plan = [
        (mass_change, seed, *containers_scene(seed, mass_change))
        for mass_change in (False, True)
        for seed in range(n)
    ]
    episodes = [Episode(scene, seed, perturbations=perts) for _, seed, scene, perts in plan]
    for (mass_change, seed, scene, perts), rollout in zip(
        plan,
        ctx.evaluate(predictor, "ur10-containers", episodes, condition_on=CONDITION_ON, halt=LOOP_POLICY),
        strict=True,
    ):
        o, perts = rollout.outcome, rollout.perturbations  # as applied in the episode
        tests.wins[mass_change] += bool(o["success"])
        right = classified_before_change(rollout, scene) if mass_change else None
        applied = perts[0].applied_at_phase if perts else None
        if mass_change:
            tests.examples.append((scene, perts, rollout))
            tests.classified.append(bool(right))
            tests.changes.append(
                {"seed": seed, "lift_phase": o.get("lift_phase"), "applied_at_phase": applied}
            )
        tests.episodes.append(
            {
                "seed": seed,
                "scene": scene,
                "perturbations": [str(p) for p in perts],
                "applied_at_phase": applied,
                "classified_before_change": right,
                "outcome": o,
            }
        )
        tests.rows.append(
            [
                seed,
                f"{scene['shape']} {scene['mass']:.2f} kg",
                ", ".join(map(str, perts)) or "-",
                "-" if o.get("lift_phase") is None else f"{o['lift_phase']:.3f}",
                "-" if applied is None else f"{applied:.3f}",
                "-" if right is None else right,
                o["success"],
                f"{100 * o['placement_error_m']:.1f} cm",
                o.get("failure", ""),
            ]
        )
    return tests


def _mass_change_figure(plt, scene: dict, perts: list, rollout):
    """Figure 7.13: the predicted final (x, y) over the run of one mass-change episode (by rule the lowest
    seed's, whatever its outcome), on the targets (left) and per control tick (right)."""
    final = hand_xy(rollout)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    for (shape, category), xy in Containers.TARGETS.items():
        ax.plot(*xy, "s", ms=14, mfc="none", color="k")
        ax.annotate(f"{shape}\n{category}", xy, textcoords="offset points", xytext=(12, -8), fontsize=7)
    sc = ax.scatter(final[:, 0], final[:, 1], c=rollout.phase, s=6, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="phase")
    ax.set_title(f"predicted final position: {scene['shape']} {scene['mass']:.2f} kg, {perts[0]}", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    tick = np.arange(len(rollout.phase))
    ax2.plot(tick, final[:, 0], label="final x")
    ax2.plot(tick, final[:, 1], label="final y")
    if perts[0].applied_at_tick is not None:
        ax2.axvline(perts[0].applied_at_tick, color="k", ls=":", label="mass added")
    ax2.set_xlabel("control tick")
    ax2.set_ylabel("m")
    ax2.legend()
    return fig


def _write_report(ctx: Context, n_train: int, n: int, tests: ContainerRuns, fig) -> None:
    """The report's protocol text, the closed-loop table and Figure 7.13."""
    ctx.text(
        f"{n_train} demos (`cnmp record ur10-containers`: cube or cylinder, "
        "light or heavy, "
        "each sorted to its own target); the model is told neither, it senses them "
        "through the finger aperture "
        "and the wrist F/T sensor. Each control tick conditions the model on the current measured SM (every "
        f"channel, `condition_on={CONDITION_ON!r}`) and on the readings the loop keeps every "
        f"{LOOP_POLICY.sensor_memory_s:g} s of phase time, the last {LOOP_POLICY.sensor_memory} "
        f"(`sensor_memory={LOOP_POLICY.sensor_memory}`). Both were chosen on validation episodes "
        "(`docs/sweeps/containers-loop.md` in the repository); the memory's sweep was made after a test "
        "episode missed with the loop's default memory. "
        f"{n} test episodes without and {n} with a mass change: a light container "
        "gets the mass that makes it heavy at a random phase between "
        f"{CHANGE_AFTER_LIFT[0]:g} and {CHANGE_AFTER_LIFT[1]:g} after its own lift-off (the object held "
        f"{100 * LIFT_M:g} cm above where it rested; `@lift+D` in `--perturb`), and must then go to the "
        "heavy target. "
        "Classified before the change: at the last tick before it, the predicted final position lies within "
        f"{100 * CLASSIFIED_WITHIN_M:g} cm of the target of the container as it was (the light one).",
        "## Closed-loop success",
    )
    ctx.table(
        [
            "seed",
            "container",
            "perturbation",
            "lift-off phase",
            "applied at phase",
            "classified before the change",
            "success",
            "placement error",
            "failure",
        ],
        tests.rows,
    )
    ctx.figure(
        fig,
        "figure_7_13.png",
        "Figure 7.13: the predicted final position over the run (mass added mid-carry)",
    )


def _write_results(ctx: Context, n_train: int, n: int, tests: ContainerRuns) -> None:
    """results.json's success rates, classifications, mass changes, episodes and protocol."""
    ctx.results["success"] = {"without": tests.wins[False] / n, "with_mass_change": tests.wins[True] / n}
    ctx.results["classified_before_change"] = sum(tests.classified)
    ctx.results["mass_changes"] = tests.changes
    ctx.results["episodes"] = tests.episodes
    ctx.results["protocol"] = {
        "episodes_each": n,
        "train_demos": n_train,
        "lift_m": LIFT_M,
        "change_after_lift": CHANGE_AFTER_LIFT,
        "classified_within_m": CLASSIFIED_WITHIN_M,
        "condition_on": CONDITION_ON,
        "sensor_memory": LOOP_POLICY.sensor_memory,
        "sensor_memory_s": LOOP_POLICY.sensor_memory_s,
    }
