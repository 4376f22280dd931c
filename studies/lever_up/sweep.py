"""Chapter 3's MLP settings on validation shapes: the learning curve's last point for each setting.

    python -m studies.lever_up.sweep DATA [--split-seeds 0 1 2] [--settings JSON ...] > OUT.md

DATA: a lever-up file recorded apart from the study's (``cnmp record lever-up --seed 1 --out DATA``; the
study records its shapes with ``--seed`` 0), so no shape of the study's test split enters. For each
setting (sklearn ``MLPClassifier`` arguments over ``cnmp_cli.leverup.MLP``, ``"scaling"``: the inputs'
scaling over ``cnmp_cli.leverup.SCALING``, ``"mirror"`` over ``cnmp_cli.leverup.MIRROR``, or ``"decode"``
over ``cnmp_cli.leverup.DECODE``) and each split
seed, the
shape-level accuracy of MLP ShapeCon and ForcePose trained on 90 % of DATA's shapes and scored on the
rest (``learning_curve``). Prints a markdown table: each split's value and the median over the splits.
"""

import argparse
import json

import numpy as np

from cnmp_cli.leverup import DECODE, MIRROR, MLP, SCALING, learning_curve, load_lever_up

SETTINGS = [  # MLPClassifier arguments; "scaling", "mirror", "decode": cnmp_cli.leverup's SCALING, ...
    {},
    {"decode": "corner"},
    {"mirror": True},
    {"scaling": "per-feature"},
    {"max_iter": 1000},
    {"early_stopping": True},
]
FRACTION = 0.9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--split-seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--settings",
        nargs="+",
        type=json.loads,
        help="JSON objects instead of SETTINGS, e.g. '{\"alpha\": 0.001}'",
    )
    args = parser.parse_args()
    shapes = load_lever_up(args.data)
    seeds = args.split_seeds
    print(f"Validation shapes: `{args.data}` ({len(shapes)} shapes); MLP trained on {FRACTION:.0%} of them,")
    print(f"scored on the rest; split seeds {', '.join(map(str, seeds))}; the defaults: `{json.dumps(MLP)}`,")
    print(f"inputs scaled `{SCALING}`, mirror images {'on' if MIRROR else 'off'}, decoded per {DECODE}.")
    print()
    head = [f"ShapeCon split {s}" for s in seeds] + [
        "ShapeCon median",
        "ForcePose median",
        "SVM ShapeCon median",
    ]
    print("| MLP setting | " + " | ".join(head) + " |")
    print("| --- | " + " | ".join("---" for _ in head) + " |")
    for setting in args.settings or SETTINGS:
        acc = {"ShapeCon": [], "ForcePose": [], "SVM": []}
        for split in seeds:
            mlp = {k: v for k, v in setting.items() if k not in ("scaling", "mirror", "decode")}
            scaling, mirror = setting.get("scaling", SCALING), setting.get("mirror", MIRROR)
            decode = setting.get("decode", DECODE)
            rows = learning_curve(shapes, [FRACTION], split, split, mlp, scaling, mirror, decode)
            for r in rows:
                if r["learner"] == "MLP":
                    acc[r["features"]].append(r["shape_acc"])
                elif r["features"] == "ShapeCon":
                    acc["SVM"].append(r["shape_acc"])
        cells = [f"{100 * a:.1f} %" for a in acc["ShapeCon"]]
        cells += [f"{100 * np.median(acc[f]):.1f} %" for f in ("ShapeCon", "ForcePose", "SVM")]
        print(
            f"| `{json.dumps(setting) if setting else 'defaults'}` | " + " | ".join(cells) + " |", flush=True
        )


if __name__ == "__main__":
    main()
