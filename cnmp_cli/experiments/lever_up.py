"""Chapter 3: shape contexts for lever-up support prediction (the report of ``cnmp lever-up``)."""

from __future__ import annotations

import json

from cnmp_cli.experiments.report import Context, experiment, pct
from cnmp_cli.experiments.stats import Mean


@experiment("lever-up", "ch. 3", "Chapter 3: shape contexts for lever-up support prediction")
def _lever_up(ctx: Context) -> None:
    from cnmp_cli.leverup import record_lever_up, write_report

    data = ctx.folder / "data" / f"lever-up{'-quick' if ctx.quick else ''}.h5"
    if not data.exists():
        record_lever_up(data, n_shapes=40 if ctx.quick else 100, seed=ctx.seed)
    write_report(data, ctx.out, ctx.quick, seed=ctx.train_seed, split_seed=ctx.seed)
    curve = json.loads((ctx.out / "results.json").read_text())["learning_curve"]
    last = max(r["fraction"] for r in curve)
    best = {(r["learner"], r["features"]): r["shape_acc"] for r in curve if r["fraction"] == last}
    ctx.compare(
        f"shape-level accuracy, MLP ShapeCon / ForcePose ({pct(last)} training shapes)",
        (Mean(100 * best[("MLP", "ShapeCon")], 0, " %"), Mean(100 * best[("MLP", "ForcePose")], 0, " %")),
        "ShapeCon 90 % at 90 % of the data (Fig. 3.11), about 35 points above ForcePose (Fig. 3.10)",
        {
            "SVM": (
                Mean(100 * best[("SVM", "ShapeCon")], 0, " %"),
                Mean(100 * best[("SVM", "ForcePose")], 0, " %"),
            )
        },
    )
    # the chapter-3 report writes its own report.md and results.json; the summary rows join the latter
    results = json.loads((ctx.out / "results.json").read_text())
    (ctx.out / "results.json").write_text(json.dumps({**results, "summary": ctx.summary}, indent=1))
    ctx.own_report = True
