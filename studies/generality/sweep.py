"""The sweep that chose the packaged defaults of ``cnmp train data=FILE`` (issue 42): each candidate, a
list of Hydra overrides that states every key it sweeps, trained on every set of the development suite
and measured on the sets' valid splits only (``cnmp bench generality --split valid``: no test demo is
read); writes OUT/sweep.md and OUT/sweep.json, each candidate's runs under OUT/<candidate>.

    python -m studies.generality.sweep --out docs/bench/sweep [--seeds 1] [--jobs 2] [--only NAME ...]

``--table``: only the table again, from the candidates' generality.json already in OUT.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
from pathlib import Path

from cnmp_cli.bench.generality import TARGETS, bench_generality

NO_PATIENCE = ["trainer.patience=null", "trainer.steps=20000"]
PATIENCE = ["trainer.patience=10", "trainer.steps=20000"]
RANDOM = ["model.start_at_prior=false"]  # a prior's correction initialized as PyTorch does (the default)
CANDIDATES = {  # name -> overrides; the first is the thesis's network with the defaults before the sweep
    "thesis": ["model.prior=none", *NO_PATIENCE],
    "patience": ["model.prior=none", *PATIENCE],
    "mean-prior": ["model.prior=mean", *RANDOM, *PATIENCE],
    "shifted-prior": ["model.prior=shifted", *RANDOM, *PATIENCE],
    # observations noised in training (augmentation): a demo's own deviation cannot be told from its start
    "shifted-obs-noise-0.1": ["model.prior=shifted", *RANDOM, "trainer.obs_noise=0.1", *PATIENCE],
    "shifted-obs-noise-0.3": ["model.prior=shifted", *RANDOM, "trainer.obs_noise=0.3", *PATIENCE],
    # the untrained network is the prior itself, validated before the first step (model.start_at_prior)
    "shifted-start": ["model.prior=shifted", "model.start_at_prior=true", *PATIENCE],
}
FIGURES = ("pairs_better", "ratio_shifted", "ratio_best", "cases_better")


def summary(name: str, results: dict) -> dict:
    """A candidate's valid figures (mean over its seeds) and its training time and steps."""
    overall = results["overall"]["valid"]
    times = [t for per_set in results["train_s"].values() for t in per_set]
    steps = [s for per_set in results["steps_run"].values() for s in per_set]
    pairs = {f"{p['set']} ({p['cond']})": p["ratio_shifted"] for p in results["pairs"]["valid"]}
    return {
        "name": name,
        "overrides": results["overrides"],
        **{key: overall[key]["mean_half"][0] for key in FIGURES},
        "median_train_s": statistics.median(times),
        "median_steps": statistics.median(steps),
        "ratio_shifted_per_pair": pairs,
    }


def markdown(rows: list[dict], seeds: int, jobs: int) -> str:
    lines = [
        "# The sweep of the packaged defaults (valid splits only)",
        "",
        f"`python -m studies.generality.sweep --seeds {seeds} --jobs {jobs}` (this file and sweep.json; "
        f"trainings {jobs} side by side, each on one thread). Each candidate is trained on every set of the "
        "development suite (docs/bench/generality.md) and measured on the valid demos only, as "
        "`cnmp bench generality --split valid`; the valid demos also choose each "
        "run's best checkpoint. A figure is the mean over the training seeds.",
        "",
        "| candidate | overrides | pairs better than the shifted mean | geo. mean CNMP / shifted mean | "
        "geo. mean CNMP / best per demo | demos better than the shifted mean | median training s | "
        "median steps |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | `{' '.join(r['overrides'])}` | {r['pairs_better'] * 100:.0f} % | "
            f"{r['ratio_shifted']:.2f} | {r['ratio_best']:.2f} | {r['cases_better'] * 100:.0f} % | "
            f"{r['median_train_s']:.0f} | {r['median_steps']:.0f} |"
        )
    if any(_before_start_at_prior(r["overrides"]) for r in rows):
        lines += [
            "",
            "A candidate with a prior whose overrides here do not name `model.start_at_prior` ran before "
            "that key existed: its network's correction started from PyTorch's initialization, what "
            "`model.start_at_prior=false` gives now (its entry in `CANDIDATES` names it).",
        ]
    lines += [
        "",
        f"Targets (on the test splits): pairs ≥ {TARGETS['pairs_better'] * 100:.0f} %, CNMP / shifted mean "
        f"≤ {TARGETS['ratio_shifted']}, CNMP / best ≤ {TARGETS['ratio_best']}.",
        "",
        "## CNMP / shifted mean per (set, conditioning), valid",
        "",
        f"| pair | {' | '.join(r['name'] for r in rows)} |",
        f"| --- | {' | '.join('---' for _ in rows)} |",
    ]
    for pair in rows[0]["ratio_shifted_per_pair"]:
        cells = " | ".join(f"{r['ratio_shifted_per_pair'][pair]:.2f}" for r in rows)
        lines.append(f"| {pair} | {cells} |")
    return "\n".join(lines) + "\n"


def _before_start_at_prior(overrides: list[str]) -> bool:
    """Whether a candidate's recorded overrides set a prior but not ``model.start_at_prior``."""
    has_prior = any(o.startswith("model.prior=") and o != "model.prior=none" for o in overrides)
    return has_prior and not any(o.startswith("model.start_at_prior=") for o in overrides)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--only", nargs="+", choices=list(CANDIDATES), help="run these candidates only")
    parser.add_argument("--table", action="store_true", help="run none: the table of those in OUT")
    args = parser.parse_args()
    rows = []
    for name, overrides in CANDIDATES.items():
        folder = args.out / name
        if args.table or (args.only and name not in args.only):
            if not (folder / "generality.json").exists():
                continue
            results = json.loads((folder / "generality.json").read_text())
        else:
            print(f"candidate {name}: {' '.join(overrides)}", flush=True)
            made = next((f for f in args.out.glob("*/generality/data") if f.is_dir()), None)
            if made is not None and not (folder / "generality" / "data").exists():
                shutil.copytree(made, folder / "generality" / "data")  # the same suite, made once
            results = bench_generality(
                folder,
                args.seeds,
                jobs=args.jobs,
                overrides=overrides,
                splits=("valid",),
                log=print,
                reference=False,
            )
        rows.append(summary(name, results))
    (args.out / "sweep.json").write_text(json.dumps(rows, indent=1))
    (args.out / "sweep.md").write_text(markdown(rows, args.seeds, args.jobs))
    print((args.out / "sweep.md").read_text())


if __name__ == "__main__":
    main()
