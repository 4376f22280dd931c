"""§7.3's moved-obstacle protocol on validation cases: how often a ur10-visual model adapts.

    python scripts/visual_moved_validation.py RUN [RUN ...] [--wanted 10] [--most 40] [--jobs 2] [--ensemble]

RUN: run folders of ``cnmp train task=ur10-visual`` (each reads its own recording). Each model's best
checkpoint (with ``--ensemble``, the runs' best checkpoints as one ``Ensemble``) runs §7.3's protocol
(``moved_cases``: still and blind runs, a case kept when the blind run touches the moved obstacle and the
expert solves the moved scene, the kept cases run adapted) on cases drawn from ``VALID_STREAM``, a stream
apart from the training scenes and from §7.3's test cases, so that settings can be chosen on them. Prints
a markdown table: per run, the cases kept of those drawn, the still, blind and adapted successes in the
kept cases (placed within 3 cm, upright, nothing touched), how many adapted runs touched the moved
obstacle, and the still successes over every drawn case. No test case enters.
"""

import argparse
from functools import partial

from cnmp_cli.data.format import load_demos
from cnmp_cli.execute import evaluate
from cnmp_cli.experiments.visual import VALID_STREAM, moved_cases, place_height, touched_moved
from cnmp_cli.predict import Ensemble
from cnmp_cli.run import Run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--wanted", type=int, default=10, help="kept cases to run adapted")
    parser.add_argument("--most", type=int, default=40, help="cases drawn at most")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--ensemble", action="store_true", help="the runs' best models as one Ensemble")
    args = parser.parse_args()
    header = [
        "run",
        "image head, training seed",
        "kept / drawn",
        "still",
        "blind",
        "adapted",
        "adapted touched",
        "still, all",
    ]
    print("| " + " | ".join(header) + " |")
    print("| " + " | ".join("---" for _ in header) + " |")
    groups = [args.runs] if args.ensemble else [[path] for path in args.runs]
    for paths in groups:
        run, path = Run(paths[0]), " + ".join(paths)
        predictor = Ensemble([Run(p).best() for p in paths]) if args.ensemble else run.best()
        run_episodes = partial(evaluate, predictor, "ur10-visual", jobs=args.jobs)
        place_z = place_height(load_demos(run.dataset))
        cases, kept = moved_cases(run_episodes, 0, place_z, args.wanted, args.most, 10, VALID_STREAM)
        wins = [
            sum(bool(cases[i][r].outcome["success"]) for i in kept) for r in ("still", "blind", "adapted")
        ]
        touched = sum(touched_moved(cases[i]["adapted"]) for i in kept)
        still_all = sum(bool(c["still"].outcome["success"]) for c in cases)
        seeds = ", ".join(str(Run(p).config["trainer"]["seed"]) for p in paths)
        setting = f"{run.config['model'].get('image_head', 'flatten')}, seed {seeds}"
        cells = [f"{len(kept)}/{len(cases)}"] + [f"{w}/{len(kept)}" for w in wins]
        cells += [f"{touched}/{len(kept)}", f"{still_all}/{len(cases)}"]
        print(f"| {path} | {setting} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
