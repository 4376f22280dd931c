"""§7.3's moved-obstacle protocol on validation cases: how often a ur10-visual model adapts.

    python -m studies.visual.moved_validation RUN [RUN ...] [--wanted 10] [--most 40] [--jobs 2] [--ensemble]
        [--cases] [--adapt-all]

RUN: run folders of ``cnmp train task=ur10-visual`` (each reads its own recording). Each model's best
checkpoint (with ``--ensemble``, the runs' best checkpoints as one ``Ensemble``) runs §7.3's protocol
(``moved_cases``: still and blind runs, a case kept when the blind run touches the moved obstacle and the
expert solves the moved scene, the kept cases run adapted) on cases drawn from ``VALID_STREAM``, a stream
apart from the training scenes and from §7.3's test cases, so that settings can be chosen on them. Prints
a markdown table: per run, the cases kept of those drawn, the still, blind and adapted successes in the
kept cases (placed within 3 cm, upright, nothing touched), how many adapted runs touched the moved
obstacle, the still successes over every drawn case, and the median and 90th percentile of the placement
errors. No test case enters. With ``--cases``, the table
is followed by one line per run's kept case (with ``--adapt-all``, per drawn case): the moved room's
gap between the walls, and the least clearance to the moved room's walls (room units, negative inside a
wall) of the adapted run's executed path and of its plan (the point it commanded at each tick), both
after the move, and of the expert's whole path in the moved scene, so that a touch can be told apart as
the plan's or the tracking's. With ``--adapt-all``,
every drawn case runs adapted and the expert is run in every moved scene: the last column gives the
adapted successes over the drawn cases whose moved scene the expert solves, the same cases for every
model (with ``--wanted`` above ``--most``, every model draws all ``--most``), a measure that does not
depend on its blind runs.
"""

import argparse
from functools import partial

import numpy as np

from cnmp_cli.data.format import load_demos
from cnmp_cli.execute import evaluate
from cnmp_cli.experiments.visual import VALID_STREAM, moved_cases, moved_room, place_height, touched_moved
from cnmp_cli.predict import Ensemble, Predictor
from cnmp_cli.run import Run
from cnmp_cli.tasks import geometry
from cnmp_cli.tasks.visual import Visual


def case_line(case: dict) -> str:
    """One case run adapted: the moved room's gap, the adapted run's verdict, and the least clearance of
    its executed path and of its plan after the move and of the expert's path in the moved scene."""
    room = moved_room(case["scene"]["room"], case["move"][1])
    rollout = case["adapted"]
    after = rollout.perturbations[0].applied_at_tick
    xy = {"executed": rollout.measured[after:, :2], "plan": rollout.predicted[after:, :2]}
    xy["expert"] = Visual.path(dict(case["scene"], room=room))
    clearance = {k: geometry.room_clearance(Visual.to_room(v), room) for k, v in xy.items()}
    gap = geometry.room_gap(room)
    outcome = rollout.outcome
    if outcome["success"]:
        verdict = "succeeds"
    else:
        touched = ", ".join(f"obstacle {k} at tick {v}" for k, v in outcome.get("touched_watch", {}).items())
        verdict = (
            f"fails (placed {100 * outcome['placement_error_m']:.1f} cm off"
            f"{', upright' if outcome.get('upright', True) else ', not upright'}"
            f"{', touched ' + touched if touched else ''}"
            f"{', ' + outcome['failure'] if outcome.get('failure') else ''})"
        )
    return (
        f"  case {case['case']} (move {case['move'][1]:+.3f} m, gap {gap:.3f}): adapted {verdict}; "
        "least clearance after the "
        + ", ".join(f"move: {k} {v:.3f}" if k == "executed" else f"{k} {v:.3f}" for k, v in clearance.items())
    )


def placed_off(rollouts: list) -> str:
    """The median and 90th percentile of the rollouts' placement errors, in cm."""
    off = 100 * np.array([r.outcome["placement_error_m"] for r in rollouts])
    return f"{np.median(off):.2f} / {np.percentile(off, 90):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--wanted", type=int, default=10, help="kept cases to run adapted")
    parser.add_argument("--most", type=int, default=40, help="cases drawn at most")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--ensemble", action="store_true", help="the runs' best models as one Ensemble")
    parser.add_argument("--cases", action="store_true", help="a line per kept case: gap and clearances")
    parser.add_argument("--adapt-all", action="store_true", help="every drawn case runs adapted")
    args = parser.parse_args()
    header = [
        "run",
        "image head, training seed, recording's wall_gap",
        "kept / drawn",
        "still",
        "blind",
        "adapted",
        "adapted touched",
        "still, all",
        "adapted, all the expert solves",
        "placed off (cm), median / 90th percentile: still, all; adapted, all the expert solves",
    ]
    print("| " + " | ".join(header) + " |")
    print("| " + " | ".join("---" for _ in header) + " |")
    groups = [args.runs] if args.ensemble else [[path] for path in args.runs]
    details = []  # with --cases, a line per case run adapted
    for paths in groups:
        run, path = Run(paths[0]), " + ".join(paths)
        members = [Predictor.load(p) for p in (paths if args.ensemble else paths[:1])]
        predictor = Ensemble(members) if args.ensemble else members[0]
        run_episodes = partial(evaluate, predictor, "ur10-visual", jobs=args.jobs)
        demos = load_demos(run.dataset)
        place_z = place_height(demos)
        cases, kept = moved_cases(
            run_episodes, 0, place_z, args.wanted, args.most, 10, VALID_STREAM, args.adapt_all
        )
        wins = [
            sum(bool(cases[i][r].outcome["success"]) for i in kept) for r in ("still", "blind", "adapted")
        ]
        touched = sum(touched_moved(cases[i]["adapted"]) for i in kept)
        still_all = sum(bool(c["still"].outcome["success"]) for c in cases)
        seeds = ", ".join(str(Run(p).config["trainer"]["seed"]) for p in paths)
        gap = demos.task.get("args", {}).get("wall_gap", geometry.WALL_GAP)
        setting = f"{run.config['model'].get('image_head', 'flatten')}, seed {seeds}, wall_gap {gap:g}"
        cells = [f"{len(kept)}/{len(cases)}"] + [f"{w}/{len(kept)}" for w in wins]
        cells += [f"{touched}/{len(kept)}", f"{still_all}/{len(cases)}"]
        solvable = [c for c in cases if c.get("expert_achieves_moved")]
        solved = sum(bool(c["adapted"].outcome["success"]) for c in solvable)
        cells.append(f"{solved}/{len(solvable)}" if args.adapt_all else "–")
        still_off = placed_off([c["still"] for c in cases])
        adapted_off = placed_off([c["adapted"] for c in solvable]) if args.adapt_all else "–"
        cells.append(f"{still_off}; {adapted_off}")
        print(f"| {path} | {setting} | " + " | ".join(cells) + " |", flush=True)
        if args.cases:
            shown = range(len(cases)) if args.adapt_all else kept
            details += [f"- {path}:"] + [
                case_line(cases[i]) + (" (kept)" if i in kept else "") for i in shown
            ]
    if args.cases:
        print("\n" + "\n".join(details))


if __name__ == "__main__":
    main()
