"""Chapter 3: shape contexts for lever-up support prediction (the report of ``cnmp lever-up``)."""

from __future__ import annotations

import json

from cnmp_cli.experiments.report import Context, experiment, pct
from cnmp_cli.experiments.stats import Mean

QUICK_SHAPES = 20  # --quick: a smoke run (the slow lift takes about 1.5 s a shape)


@experiment(
    "lever-up", "ch. 3", "Chapter 3: shape contexts for lever-up support prediction", trains_cnmp=False
)
def _lever_up(ctx: Context) -> None:
    from cnmp_cli.leverup import DECODE, record_lever_up, records_this_lift, write_report

    data = ctx.folder / "data" / f"lever-up{'-quick' if ctx.quick else ''}.h5"
    if not data.exists() or not records_this_lift(data):  # a recording of another lift is made again
        record_lever_up(data, n_shapes=QUICK_SHAPES if ctx.quick else 100, seed=ctx.seed)
    write_report(data, ctx.out, ctx.quick, seed=ctx.train_seed, split_seed=ctx.seed)
    curve = json.loads((ctx.out / "results.json").read_text())["learning_curve"]
    last = max(r["fraction"] for r in curve)
    thesis = "ShapeCon 90 % at 90 % of the data (Fig. 3.11), about 35 points above ForcePose (Fig. 3.10)"
    # the headline decides each corner on its own, as the thesis does; edge decoding is a departure beside it
    decisions = {"shape_acc_per_corner": ("each corner decided on its own (the thesis's decision)", thesis)}
    if DECODE != "corner":
        decisions["shape_acc"] = (
            f"decided as {DECODE!r} (`DECODE`, a departure: the two corners of one edge)",
            "the thesis decides per corner (row above)",
        )
    for key, (how, reported) in decisions.items():
        best = {(r["learner"], r["features"]): r[key] for r in curve if r["fraction"] == last}
        pair = {
            lr: tuple(Mean(100 * best[(lr, f)], 0, " %") for f in ("ShapeCon", "ForcePose"))
            for lr in ("MLP", "SVM")
        }
        ctx.compare(
            f"shape-level accuracy, MLP ShapeCon / ForcePose ({pct(last)} training shapes), {how}",
            pair["MLP"],
            reported,
            {"SVM": pair["SVM"]},
        )
    # the chapter-3 report writes its own report.md and results.json; the summary rows join the latter
    results = json.loads((ctx.out / "results.json").read_text())
    (ctx.out / "results.json").write_text(json.dumps({**results, "summary": ctx.summary}, indent=1))
    ctx.own_report = True
