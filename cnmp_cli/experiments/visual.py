"""§7.3: dynamic visual conditioning; the UR10 avoids obstacles seen by a camera, moved mid-run."""

from __future__ import annotations

import numpy as np

from cnmp_cli.execute import Episode, Perturbation
from cnmp_cli.experiments.report import Context, experiment, pyplot, quick_steps
from cnmp_cli.predict import Observation
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.robot import Visual

MOVE = [0.06, 0.0]  # the floor-side obstacle moves 6 cm into the room (across the path) ...
MOVE_AT = 0.3  # ... at this phase
VISUAL_DEMOS = 1500  # in scenes of 3 paths: see the report's text for why not the thesis's 500
VISUAL_PATHS_PER_SCENE = 3


@experiment(
    "ur10-visual", "§7.3", "§7.3 Dynamic visual conditioning: the UR10 avoids obstacles moved mid-run"
)
def _visual(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record(
        "ur10-visual",
        *((12, 2) if ctx.quick else (VISUAL_DEMOS, None)),
        task_args={"paths_per_scene": VISUAL_PATHS_PER_SCENE},
    )
    predictor = ctx.train(demos, quick_steps(ctx, 300))
    n_train = len(demos.split("train"))
    place_z = float(np.mean([d.obs["tcp"][-1, 2] for d in demos.split("train")]))
    seeds = range(1) if ctx.quick else range(10)
    rows, wins = [], {"still": 0, "moved": 0}
    crossed = {"still": 0, "moved": 0}
    shown, rooms = {}, {}
    episodes, cases = [], []
    for seed in seeds:
        # the scene's place target (its x is drawn per scene, independently of the obstacles): as in
        # §7.2's start + end conditioning, the CNMP is given it at t = 1, besides the measured start
        scene = Visual.draw_room(np.random.default_rng(1000 + seed))
        rooms[seed], target = scene["room"], Visual.path(scene)[-1]
        goal = Observation(1.0, {"tcp": np.array([*target, place_z])})
        for case in ("still", "moved"):
            perts = [Perturbation("obstacle", list(MOVE), MOVE_AT)] if case == "moved" else []
            episodes.append(Episode(scene, 1000 + seed, [goal], None, perts))
            cases.append((seed, case))
    for (seed, case), rollout in zip(cases, ctx.evaluate(predictor, "ur10-visual", episodes), strict=True):
        o = rollout.outcome
        wins[case] += bool(o["success"])
        far_side = bool(rollout.measured[-1, 1] < Visual.REGION_Y[1] + 0.05)
        crossed[case] += far_side and not o["touched"]
        rows.append(
            [
                1000 + seed,
                case,
                o["success"],
                f"{100 * o['placement_error_m']:.1f} cm",
                o["touched"],
                far_side,
                o.get("failure", ""),
            ]
        )
        if seed == seeds[0]:
            shown[case] = rollout
    fig, ax = plt.subplots(figsize=(6, 6))
    for k, (u0, u1, v0, v1) in enumerate(geometry.room_walls(rooms[seeds[0]])):
        corners = Visual.to_table(np.array([[u0, v0], [u1, v1]]))
        for moved, style in ((False, "-"), (True, ":")):
            shift = np.array(MOVE) if moved and k == 0 else np.zeros(2)
            (x0, y0), (x1, y1) = corners + shift
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "r" + style)
    for case, color in (("still", "tab:blue"), ("moved", "tab:green")):
        r = shown[case]
        ax.plot(r.measured[:, 0], r.measured[:, 1], color=color, label=f"executed, obstacle {case}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    n = len(seeds)
    ctx.text(
        f"{n_train} demos (`cnmp record ur10-visual --n-demos {n_train} --arg "
        f"paths_per_scene={VISUAL_PATHS_PER_SCENE}`: two red obstacles per scene, a fixed top-down camera, "
        f"{VISUAL_PATHS_PER_SCENE} paths with other start and end points per scene; the thesis recorded "
        "500 demos, one per scene). The CNMP drives the simulated UR10 with "
        "`cnmp execute`. In each test scene "
        f"(seeds {', '.join(str(1000 + s) for s in seeds)}) it runs once with the obstacles still "
        "and once with the floor-side obstacle "
        f"moved by {MOVE} m at phase {MOVE_AT}: the camera image is re-rendered "
        "and the conditioning rebuilt. Each run is conditioned on the measured start and on the scene's "
        "place target at t = 1 (its x is drawn per scene, independently of the obstacles, so no image "
        "tells it). "
        "Success: the object placed within 3 cm of the target, upright, no obstacle touched. Crossed clear "
        "(a weaker check of this tool's, not a criterion of the thesis, whose §7.3 states none): the "
        "gripper ends on the far side of the table, within 5 cm of the target's y, and no obstacle was "
        "touched.",
        "## Closed-loop success (Figure 7.6)",
    )
    ctx.table(
        ["seed", "obstacles", "success", "placement error", "touched", "crossed to the far side", "failure"],
        rows,
    )
    ctx.figure(fig, "figure_7_6.png", "Figure 7.6: executed gripper paths; dotted: the moved obstacle")
    ctx.results["success"] = {case: wins[case] / n for case in wins}
    ctx.results["crossed_clear"] = {case: crossed[case] / n for case in crossed}
    ctx.compare(
        "success (placed within 3 cm), obstacles still / moved mid-run",
        f"{wins['still']}/{n} / {wins['moved']}/{n}",
        "not reported",
        {"ProMP": "n/a (no image input)"},
    )
    ctx.compare(
        "crossed clear, obstacles still / moved mid-run",
        f"{crossed['still']}/{n} / {crossed['moved']}/{n}",
        "adapts in the shown runs",
        {"ProMP": "n/a (no image input)"},
    )
