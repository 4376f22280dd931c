"""§7.3's closed loop on the validation scenes: how often a ur10-visual model places the object.

    python -m studies.visual.validation RUN [RUN ...] [--jobs 2] > OUT.md

RUN: run folders of ``cnmp train task=ur10-visual`` (each reads its own recording). Each model's best
checkpoint (``model.safetensors``, kept by val_mae) and its last weights (``last.safetensors``) run the
closed loop as §7.3 runs its *still* cases (given the measured start and the place target at t = 1,
nothing moved) in the scenes of the recording's validation demos, which never enter training and are
drawn apart from §7.3's test cases. Prints a markdown table: per run, the step of the best checkpoint, its
val_mae, and for both weights the runs placed within 3 cm without a touch and the median placement error.
No test case enters.
"""

import argparse

import numpy as np

from cnmp_cli.data.format import load_demos
from cnmp_cli.execute import evaluate
from cnmp_cli.experiments.visual import place_height, visual_episode
from cnmp_cli.predict import Predictor
from cnmp_cli.run import LAST, Run

VALID_SEED = 2000  # the episodes' seeds: VALID_SEED + i


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    header = ["run", "trainer.val_condition_at", "best step", "best val_mae"]
    header += [f"{w}: {m}" for w in ("best", "last") for m in ("placed", "median error")]
    print("| " + " | ".join(header) + " |")
    print("| " + " | ".join("---" for _ in header) + " |")
    for path in args.runs:
        run = Run(path)
        demos = load_demos(run.dataset)
        place_z = place_height(demos)
        scenes = [d.scene for d in demos.split("valid")]
        episodes = [visual_episode(s, VALID_SEED + i, place_z) for i, s in enumerate(scenes)]
        best = min(run.metrics(), key=lambda r: r["val_mae"])
        cells = []
        for predictor in (Predictor.load(run.path), Predictor.from_checkpoint(run.path / LAST, run.path)):
            outcomes = [r.outcome for r in evaluate(predictor, "ur10-visual", episodes, jobs=args.jobs)]
            placed = sum(bool(o["success"]) for o in outcomes)
            error = 100 * float(np.median([o["placement_error_m"] for o in outcomes]))
            cells += [f"{placed}/{len(outcomes)}", f"{error:.1f} cm"]
        at = run.config["trainer"].get("val_condition_at", [0.0])
        print(f"| {path} | {at} | {best['step']:.0f} | {best['val_mae']:.4f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
