"""§7.3: dynamic visual conditioning; the UR10 avoids obstacles seen by a camera, moved mid-run.

A move counts only where it demands re-planning and can be solved: test scenes and moves (into the path
of the demos' strategy in the scene as it was, ahead of the gripper) are drawn from a fixed sequence, and a
scene is kept when the model's blind run (the obstacle moved, the camera image not
re-rendered) touches the moved obstacle and the scripted expert solves the moved scene; in the kept scenes
the adapted run (the image re-rendered) is reported beside the blind one."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from cnmp_cli.execute import Episode, Perturbation
from cnmp_cli.experiments.report import (
    TEST_SEED,
    Context,
    cnmp_words,
    experiment,
    member_count,
    pyplot,
    quick_steps,
)
from cnmp_cli.experiments.stats import Count
from cnmp_cli.predict import Ensemble, Observation, Predictor
from cnmp_cli.sim.expert import CONTROL_HZ
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.visual import Visual

MOVE_M = (0.08, 0.2)  # the floor-side obstacle moves this far along the path, either way (uniform) ...
MOVE_AT = 0.3  # ... at this phase, when the gripper has just lifted the object (room u below 0.1)
ONTO_ARM_S = 0.1  # a touch this soon after the move is the obstacle put onto the arm: not a blind path's
VISUAL_DEMOS = 1500  # in scenes of 3 paths: see the report's text for why not the thesis's 500
THESIS_DEMOS = 500  # one per scene (§7.3)
VISUAL_PATHS_PER_SCENE = 3
VISUAL_MEMBERS = 3  # the CNMP: an ensemble of this many training seeds (docs/sweeps/visual-moved-rooms.md)
CASE_SCENES = 10_000  # scenes a test case may draw before one has a fair move that blocks its path
MOVED = 0  # the index of the moved obstacle in the scene's watched bodies (the floor-side wall)
# cases for choosing settings (studies/visual/moved_validation.py), a stream apart from the test's
VALID_STREAM = 3_000_017


def moved_room(room, shift_y: float) -> list[float]:
    """``room`` (6,) with its floor-side wall moved ``shift_y`` m along the table's y (the path's axis)."""
    span = Visual.REGION_Y[1] - Visual.REGION_Y[0]  # table y per room u
    moved = list(room)
    moved[0] += shift_y / span
    return moved


# a moved room's walls keep their edges where a random room's lie (0.15-0.85 along the path) ...
HALF_WIDEST = geometry.WALL_WIDTH[1] / 2
FAIR_EDGES = (geometry.WALL_X[0] - HALF_WIDEST, geometry.WALL_X[1] + HALF_WIDEST)
FAIR_GAP = Visual.GAPS[0]  # ... and this gap between them at least (a random room's: WALL_GAP) ...
VISUAL_WALL_GAP = FAIR_GAP  # ... so the demos' rooms keep this gap at least: they cover every moved room


def fair_moved_room(room) -> bool:
    """Whether a moved ``room`` (6,) is a fair test: its walls' edges lie within ``FAIR_EDGES`` along the
    path, as a random room's do (clear of the start and the target, and ahead of the gripper at the move),
    and the heuristic path's margins fit between them. The gap may be narrower (``FAIR_GAP``) than a
    random room's (``WALL_GAP``): moving a wall into the path squeezes it (§7.3 records its demos with
    gaps down to ``VISUAL_WALL_GAP``, so that its demos cover such rooms)."""
    gap = geometry.room_gap(room)
    edges = all(FAIR_EDGES[0] <= u0 and u1 <= FAIR_EDGES[1] for u0, u1, _, _ in geometry.room_walls(room))
    return edges and gap >= FAIR_GAP


def draw_case(seed: int, i: int, stream: int = TEST_SEED) -> tuple[dict, list[float]]:
    """Test case ``i``: a scene (from the test stream ``[TEST_SEED + seed, i]``, apart from the training
    rooms; another ``stream``, e.g. ``VALID_STREAM``, draws cases of its own) and an obstacle move [dx, dy]
    (m) along the path into the scene's heuristic path (the path of the demos' strategy in the scene as it
    was runs into the moved obstacle) that leaves a fair room (``fair_moved_room``) with a heuristic path
    from the scene's start and end that clears both walls."""
    rng = np.random.default_rng([stream + seed, i])
    phase = np.linspace(0, 1, Visual.PATH_POINTS)
    for _ in range(CASE_SCENES):
        scene = Visual.draw_room(rng)
        old_path = geometry.room_path(scene["room"], scene["y_start"], scene["y_end"], phase)
        for _ in range(20):
            shift = float(rng.choice([-1.0, 1.0]) * rng.uniform(*MOVE_M))
            room = np.array(moved_room(scene["room"], shift))
            blocks = geometry.room_clearance(old_path, room) < 0.0
            path = geometry.room_path(room, scene["y_start"], scene["y_end"], phase)
            clears = geometry.room_clearance(path, room) >= geometry.ROOM_CLEARANCE
            if blocks and clears and fair_moved_room(room):
                return scene, [0.0, shift]
    raise RuntimeError(f"§7.3 test case {i} of seed {seed}: no fair blocking move in {CASE_SCENES} scenes")


def place_height(demos) -> float:
    """The gripper's height (m) at the end of ``demos``' training demos, averaged: the place target's z."""
    return float(np.mean([d.obs["tcp"][-1, 2] for d in demos.split("train")]))


def visual_episode(
    scene: dict, seed: int, place_z: float, move: list[float] | None = None, seen: bool = True
) -> Episode:
    """A run in ``scene``, the CNMP given the scene's place target at t = 1 besides the measured start (its
    x is drawn per scene, independently of the obstacles; as in §7.2's start + end conditioning), with the
    obstacle ``move`` [dx, dy] (m) at ``MOVE_AT``, re-rendered (``seen``) or not."""
    goal = Observation(1.0, {"tcp": np.array([*Visual.path(scene)[-1], place_z])})
    perts = [] if move is None else [Perturbation("obstacle", list(move), MOVE_AT, seen=seen)]
    return Episode(scene, seed, [goal], None, perts)


def touched_moved(rollout) -> bool:
    """Whether the run touched the moved obstacle after the move (a touch within ``ONTO_ARM_S`` of it,
    the obstacle put onto the arm, does not count)."""
    tick = rollout.outcome.get("touched_watch", {}).get(str(MOVED))
    moved_at = rollout.perturbations[0].applied_at_tick if rollout.perturbations else None
    return tick is not None and moved_at is not None and tick > moved_at + ONTO_ARM_S * CONTROL_HZ


def moved_cases(
    run_episodes,
    seed: int,
    place_z: float,
    wanted: int,
    most: int,
    batch: int,
    stream: int = TEST_SEED,
    adapt_all: bool = False,
) -> tuple[list[dict], list[int]]:
    """§7.3's cases ``draw_case(seed, i, stream)`` in order, ``batch`` at a time: each runs *still* and
    *blind* (``run_episodes(episodes) -> rollouts``, the model's closed loop); a case is kept when its blind
    run touches the moved obstacle and the scripted expert solves the moved scene, until ``wanted`` are
    kept or ``most`` drawn; the kept cases then run *adapted* (with ``adapt_all``, every drawn case, each
    with the expert's verdict on its moved scene: a measure that does not depend on the model's blind run).
    Every drawn case (a dict: case, scene, move, still, blind[, expert_achieves_moved, adapted]) and the kept
    ones' indices."""

    def episode(scene: dict, i: int, move: list[float] | None, seen: bool = True) -> Episode:
        return visual_episode(scene, stream + seed + i, place_z, move, seen)

    demonstrator = Visual()  # the scripted expert, run in a moved scene as a static one
    cases, kept = [], []
    try:
        while len(kept) < wanted and len(cases) < most:
            draws = [(len(cases) + j, *draw_case(seed, len(cases) + j, stream)) for j in range(batch)]
            draws = draws[: most - len(cases)]
            episodes = []
            for i, scene, move in draws:  # still, then blind
                episodes += [episode(scene, i, None), episode(scene, i, move, seen=False)]
            rollouts = run_episodes(episodes)
            for k, (i, scene, move) in enumerate(draws):
                still, blind = rollouts[2 * k], rollouts[2 * k + 1]
                case = {"case": i, "scene": scene, "move": move, "still": still, "blind": blind}
                # a blind touch: the move demands re-planning; can the demonstrator solve the moved scene?
                touched = touched_moved(blind)
                if touched or adapt_all:
                    moved = dict(scene, room=moved_room(scene["room"], move[1]))
                    case["expert_achieves_moved"] = demonstrator.run_expert(moved)[0]
                    if case["expert_achieves_moved"] and touched:
                        kept.append(i)
                cases.append(case)
                if len(kept) == wanted:  # the cases drawn are those up to the last one kept
                    break
    finally:
        demonstrator.close()
    adapting = range(len(cases)) if adapt_all else kept
    adapted = run_episodes([episode(cases[i]["scene"], i, cases[i]["move"]) for i in adapting])
    for i, rollout in zip(adapting, adapted, strict=True):
        cases[i]["adapted"] = rollout
    return cases, kept


@dataclass
class KeptCases:
    """§7.3's test cases as ``moved_cases`` drew and ran them, and what they give."""

    cases: list[dict]  # every drawn case: case, scene, move, still, blind[, expert_achieves_moved, adapted]
    kept: list[int]  # the indices of the kept cases
    wanted: int  # kept cases wanted ...
    most: int  # ... of at most this many drawn
    infeasible: int  # blind runs that touched the moved obstacle where the expert fails the moved scene
    wins: dict[str, int]  # successes among the kept cases: still, blind, adapted


@experiment(
    "ur10-visual", "§7.3", "§7.3 Dynamic visual conditioning: the UR10 avoids obstacles moved mid-run"
)
def _visual(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record(
        "ur10-visual",
        *((12, 2) if ctx.quick else (VISUAL_DEMOS, None)),
        task_args={"paths_per_scene": VISUAL_PATHS_PER_SCENE, "wall_gap": VISUAL_WALL_GAP},
    )
    predictor = ctx.train_ensemble(demos, quick_steps(ctx, 300), VISUAL_MEMBERS)
    n_train = len(demos.split("train"))
    tests = _run_kept_cases(ctx, predictor, place_height(demos))
    fig = _paths_figure(plt, tests.cases[tests.kept[0]] if tests.kept else tests.cases[0])
    _write_report(ctx, predictor, n_train, tests, fig)
    _write_results(ctx, predictor, n_train, tests)
    n = len(tests.kept)
    ctx.compare(
        "success (placed within 3 cm, nothing touched) in the cases whose blind run touches the moved "
        "obstacle (so fails): still / adapted",
        (Count(tests.wins["still"], n), Count(tests.wins["adapted"], n)),
        "adapts in the shown runs (no rate reported)",
        {"ProMP": "n/a (no image input)"},
    )
    ctx.compare(
        "cases kept (blind run touches the moved obstacle, the expert solves the moved scene) / drawn",
        (Count(n, len(tests.cases)),),
        "not reported",
    )


def _run_kept_cases(ctx: Context, predictor: Predictor | Ensemble, place_z: float) -> KeptCases:
    """Draw and run the test cases (``moved_cases``) with ``predictor`` in the closed loop."""
    # few of these models' blind runs touch the moved obstacle: docs/sweeps/visual-moved-rooms.md
    wanted, most = (1, 4) if ctx.quick else (10, 200)
    batch = 2 if ctx.quick else 10

    run_episodes = partial(ctx.evaluate, predictor, "ur10-visual")
    cases, kept = moved_cases(run_episodes, ctx.seed, place_z, wanted, most, batch)
    infeasible = sum(c.get("expert_achieves_moved") is False for c in cases)
    wins = {
        run: sum(bool(cases[i][run].outcome["success"]) for i in kept)
        for run in ("still", "blind", "adapted")
    }
    return KeptCases(cases, kept, wanted, most, infeasible, wins)


def _kept_rows(tests: KeptCases) -> list[list]:
    """One row per kept case: its move, each run's success and placement error, and the adapted run's
    touch of the moved obstacle and failure."""
    rows = []
    for i in tests.kept:
        case = tests.cases[i]
        rows.append(
            [i, f"{case['move'][1]:+.3f}"]
            + sum(
                (
                    [case[run].outcome["success"], f"{100 * case[run].outcome['placement_error_m']:.1f} cm"]
                    for run in ("still", "blind", "adapted")
                ),
                [],
            )
            + [touched_moved(case["adapted"]), case["adapted"].outcome.get("failure", "")]
        )
    return rows


def _paths_figure(plt, shown: dict):
    """Figure 7.6: the walls of case ``shown`` (dotted: the moved one) and its runs' executed gripper
    paths on the table."""
    fig, ax = plt.subplots(figsize=(6, 6))
    for k, (u0, u1, v0, v1) in enumerate(geometry.room_walls(shown["scene"]["room"])):
        corners = Visual.to_table(np.array([[u0, v0], [u1, v1]]))
        for moved, style in ((False, "-"), (True, ":")):
            shift = np.array(shown["move"]) if moved and k == MOVED else np.zeros(2)
            (x0, y0), (x1, y1) = corners + shift
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "r" + style)
    for run, color in (("still", "tab:blue"), ("blind", "tab:red"), ("adapted", "tab:green")):
        if run in shown:
            r = shown[run]
            ax.plot(r.measured[:, 0], r.measured[:, 1], color=color, label=f"executed, {run}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    return fig


def _write_report(ctx: Context, predictor: Predictor | Ensemble, n_train: int, tests: KeptCases, fig) -> None:
    """The report's protocol text, the table of the kept cases and Figure 7.6."""
    rows = _kept_rows(tests)
    n, wanted, most, infeasible = len(tests.kept), tests.wanted, tests.most, tests.infeasible
    ctx.text(
        f"{n_train} demos (`cnmp record ur10-visual --n-demos {n_train} --arg "
        f"paths_per_scene={VISUAL_PATHS_PER_SCENE} --arg wall_gap={VISUAL_WALL_GAP:g}`: two red obstacles "
        f"per scene, a fixed top-down camera, {VISUAL_PATHS_PER_SCENE} paths with other start and end "
        f"points per scene, the walls at least {VISUAL_WALL_GAP:g} of the path apart, where a random room "
        f"keeps {geometry.WALL_GAP:g}, so that the demos cover the rooms a move squeezes; the thesis "
        f"recorded {THESIS_DEMOS} demos, one per scene). The CNMP, "
        f"{cnmp_words(predictor, 'docs/sweeps/visual-moved-rooms.md', ctx.variant)}, drives the simulated "
        "UR10 with "
        "`cnmp execute`, conditioned on the measured start and on the scene's place target at t = 1 (its "
        "x is drawn per scene, independently of the obstacles, so no image tells it).",
        "Test cases are drawn in order from a stream apart from the training scenes (scene and seed "
        f"{TEST_SEED + ctx.seed}, case i): a scene and a move of the floor-side obstacle along the path by "
        f"{MOVE_M[0]:g} to {MOVE_M[1]:g} m either way at phase {MOVE_AT:g} (the gripper has just lifted "
        "the object), into the scene's heuristic path (the demos' strategy in the scene as it was runs into "
        f"the moved obstacle), such that the walls' edges stay within {FAIR_EDGES[0]:g}-{FAIR_EDGES[1]:g} "
        "of the path as a training room's do (clear of the start and the target, and so ahead of the "
        "gripper) and a heuristic path clears them; the gap between the walls may be narrower than in the "
        f"scene as it was (at least {FAIR_GAP:g} of the path, where a test scene keeps "
        f"{geometry.WALL_GAP:g}), as moving a wall into the path squeezes it. Each case runs "
        "*still* (no move) and *blind* (the obstacle moved, the camera image not re-rendered: the path the "
        "model takes without seeing the move). A case is kept when the blind run touches the moved obstacle "
        f"(a touch within {ONTO_ARM_S:g} s of the move, the obstacle put onto the arm, does not count), so "
        "that the move demands re-planning, and the scripted expert, given the moved scene from the start, "
        "places the object without touching anything (so that the moved scene can be solved: where the "
        "expert itself touches, the demos' strategy does not solve it); the first "
        f"{wanted} kept cases (of at most {most} drawn) are run "
        "*adapted*: the image re-rendered after the move and the conditioning rebuilt. Each training seed's "
        "model keeps its own cases (a blind path is the model's). Success: the object placed within 3 cm of "
        "the target, upright, no obstacle touched.",
        f"## Closed-loop success in the kept cases (Figure 7.6): {n} kept of {len(tests.cases)} drawn",
        f"{infeasible} more blind runs touched the moved obstacle in scenes where the expert touches too "
        "(not kept).",
    )
    ctx.table(
        [
            "case",
            "move y (m)",
            "still: success",
            "still: placement error",
            "blind: success",
            "blind: placement error",
            "adapted: success",
            "adapted: placement error",
            "adapted touched the moved obstacle",
            "adapted: failure",
        ],
        rows,
    )
    ctx.figure(
        fig,
        "figure_7_6.png",
        "Figure 7.6: executed gripper paths in the first kept case; dotted: the moved obstacle",
    )


def _write_results(ctx: Context, predictor: Predictor | Ensemble, n_train: int, tests: KeptCases) -> None:
    """results.json's cases, success counts, the thesis's demos and the protocol."""
    kept = tests.kept
    ctx.results["cases"] = [
        {
            "case": c["case"],
            "move": c["move"],
            "kept": c["case"] in kept,
            "expert_achieves_moved": c.get("expert_achieves_moved"),  # None: the blind run did not touch
            **{run: c[run].outcome for run in ("still", "blind", "adapted") if run in c},
        }
        for c in tests.cases
    ]
    ctx.results["success"] = {run: tests.wins[run] for run in tests.wins} | {
        "kept": len(kept),
        "drawn": len(tests.cases),
        "blind_touched_expert_fails": tests.infeasible,
    }
    ctx.results["thesis"] = {"demos": THESIS_DEMOS}
    ctx.results["protocol"] = {
        "train_demos": n_train,
        "paths_per_scene": VISUAL_PATHS_PER_SCENE,
        "wall_gap": VISUAL_WALL_GAP,
        "move_m": MOVE_M,
        "move_at": MOVE_AT,
        "fair_edges": FAIR_EDGES,
        "fair_gap": FAIR_GAP,
        "onto_arm_s": ONTO_ARM_S,
        "cases_wanted": tests.wanted,
        "cases_at_most": tests.most,
        "test_seed": TEST_SEED + ctx.seed,
        "cnmp_members": member_count(predictor),
    }
