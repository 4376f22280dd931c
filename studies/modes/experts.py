"""The experts on the ``modes`` task (``model.experts``): a one-Gaussian CNMP (K = 1) against K experts,
over training seeds, each from one observation where it names the mode.

    .venv/bin/python -m studies.modes.experts [--experts 1,2,4] [--seeds 0,1,2] [--steps N] [--out DOC]

Records ``datasets/modes.h5`` (24 training, 8 validation and 40 test demos, seed 0) and
``datasets/modes-fresh.h5`` (40 test demos of recording seed 1, a stream that no setting was chosen on)
once, trains each K and seed with the task's settings (``conf/task/modes.yaml``), and conditions every
validation and test demo on one of its samples, drawn (seeded) among the phases where the four modes lie
at least ``GAP`` apart (``Modes.separation``). A demo counts as recovered when the chosen expert's mean is
within ``TOL`` of it on average over the trajectory. Writes the table (validation beside test) to ``--out``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from cnmp_cli import compose_config, load_demos, record, train
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.tasks.synthetic import Modes

GAP = 0.25  # the least gap between two modes' nominal y at the observed phase
TOL = 0.05  # mean absolute error (data units) of a recovered demo


def recovered(predictor: Predictor, demos, seed: int) -> tuple[float, float]:
    """(fraction of ``demos`` recovered, median mean absolute error), each conditioned on one sample."""
    rng = np.random.default_rng([seed, 17])
    errors = []
    for demo in demos:
        phase = demo.phase()
        i = int(rng.choice(np.flatnonzero(Modes.separation(phase) >= GAP)))
        prediction = predictor.predict([Observation(float(phase[i]), {"y": demo.obs["y"][i]})], phase)
        errors.append(float(np.abs(prediction.mean[:, 0] - demo.obs["y"][:, 0]).mean()))
    return float(np.mean(np.array(errors) < TOL)), float(np.median(errors))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--experts", default="1,4")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--out", default="docs/sweeps/modes-experts.md")
    args = parser.parse_args()
    path = record("modes", "datasets/modes.h5", n_test=40, seed=0).path
    demos = load_demos(path)
    fresh = load_demos(
        record("modes", "datasets/modes-fresh.h5", n_demos=0, n_valid=0, n_test=40, seed=1).path
    )
    rows = []
    for k in (int(x) for x in args.experts.split(",")):
        for seed in (int(x) for x in args.seeds.split(",")):
            overrides = ["task=modes", f"task.dataset={path}", f"model.experts={k}", f"trainer.seed={seed}"]
            overrides += [f"trainer.steps={args.steps}"] if args.steps else []
            cfg, raw = compose_config(overrides)
            t0 = time.perf_counter()
            run = train(cfg, raw, overrides, log=lambda message: None)
            seconds = time.perf_counter() - t0
            predictor = Predictor.load(run.run_dir)
            valid, test = (
                recovered(predictor, demos.split("valid"), seed),
                recovered(predictor, demos.split("test"), seed),
            )
            new = recovered(predictor, fresh.split("test"), seed)
            rows.append((k, seed, valid, test, new, run.best_val_mae, seconds))
            print(k, seed, valid, test, new, f"{seconds:.0f} s", flush=True)
    lines = [
        "# Experts on the modes task: K = 1 (one Gaussian) against K experts",
        "",
        "Produced by `python -m studies.modes.experts"
        + (f" --experts {args.experts}" if args.experts != "1,4" else "")
        + (f" --steps {args.steps}" if args.steps else "")
        + "`. Each demo is conditioned on one sample, drawn among the phases where the modes lie at least "
        f"{GAP} apart; recovered: the chosen expert's mean within {TOL} (mean absolute error) of the demo. "
        f"{len(demos.split('valid'))} validation and {len(demos.split('test'))} test demos; the test demos "
        "of `datasets/modes.h5` were looked at while the experts' loss was chosen, the 40 fresh ones "
        "(`datasets/modes-fresh.h5`, recording seed 1) were not. The task's settings "
        "(`conf/task/modes.yaml`), `trainer.expert_loss=mixture`.",
        "",
        "| K | seed | valid recovered | valid median error | test recovered | test median error "
        "| fresh test recovered | fresh test median error | val_mae | train s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for k, seed, (v_rate, v_err), (t_rate, t_err), (f_rate, f_err), val_mae, seconds in rows:
        cells = [
            f"{v_rate:.0%}",
            f"{v_err:.4f}",
            f"{t_rate:.0%}",
            f"{t_err:.4f}",
            f"{f_rate:.0%}",
            f"{f_err:.4f}",
        ]
        cells.append(f"{val_mae:.4f}")
        lines.append(f"| {k} | {seed} | " + " | ".join(cells) + f" | {seconds:.0f} |")
    lines += [
        "",
        "| K | valid recovered, median of seeds | test recovered, median of seeds | test, every seed "
        "| fresh test, every seed |",
        "| --- | --- | --- | --- | --- |",
    ]
    for k in sorted({r[0] for r in rows}):
        mine = [r for r in rows if r[0] == k]
        lines.append(
            f"| {k} | {np.median([r[2][0] for r in mine]):.0%} | {np.median([r[3][0] for r in mine]):.0%} | "
            + ", ".join(f"{r[3][0]:.0%}" for r in mine)
            + " | "
            + ", ".join(f"{r[4][0]:.0%}" for r in mine)
            + " |"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
