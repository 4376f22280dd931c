"""``cnmp predict``: a trained CNMP conditioned on what the user gives, or on each demo of a split
(``cnmp_cli.predict``)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from cnmp_cli.commands.common import app, console, warn_outside_training
from cnmp_cli.errors import CnmpError

MAX_STEPS = 1_000_000  # query points of one prediction
PREDICT_STEPS = 200  # the default query points (--split predicts at each demo's own phases)


@app.command()
def predict(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    member: list[Path] = typer.Option(
        [], "--member", help="another run on the same data: predict as their ensemble; repeatable"
    ),
    cond: list[str] = typer.Option([], "--cond", help="a condition, e.g. t=0.2,x=0.2,y=-0.37; repeatable"),
    cond_file: Path | None = typer.Option(None, "--cond-file", help="CSV of conditions: t,<channel>..."),
    params: str | None = typer.Option(None, "--params", help="task parameters, e.g. h_o=3,h_w=3"),
    demo: str | None = typer.Option(None, "--demo", help="take image/params from this demo (and plot it)"),
    data: Path | None = typer.Option(None, "--data", help="demonstration file (default: the run's dataset)"),
    steps: int = typer.Option(
        PREDICT_STEPS, "--steps", min=2, max=MAX_STEPS, help="query points over t in [0, 1]"
    ),
    sigma_lw: float | None = typer.Option(
        None, "--sigma-lw", help="LW aggregation width (> 0); 'inf' = plain mean"
    ),
    out: Path | None = typer.Option(None, "--out", help="write the prediction: .h5, .csv or .npz"),
    plot: Path | None = typer.Option(None, "--plot", help="write a PNG like the thesis's Figure 7.2"),
    force: bool = typer.Option(False, "--force", help="replace an --out file of another kind"),
    split: str | None = typer.Option(
        None, "--split", help="predict every demo of this split (e.g. test) and report its error; --out: CSV"
    ),
    condition_at: str | None = typer.Option(
        None,
        "--condition-at",
        help="with --split: fractions of each demo to condition on, e.g. 0,1 "
        "(default: the run's trainer.val_condition_at)",
    ),
) -> None:
    """Condition a trained CNMP on any subset of channels and predict the whole trajectory."""
    from cnmp_cli.outputs import PLOT, PREDICTION, check_output, claim
    from cnmp_cli.predict import predict_run

    if split is not None:
        given = {"--cond": cond, "--cond-file": cond_file, "--params": params, "--demo": demo, "--plot": plot}
        given |= {"--sigma-lw": sigma_lw is not None, "--steps": steps != PREDICT_STEPS}  # its own phases
        clash = [name for name, value in given.items() if value]
        if clash:
            raise CnmpError(f"--split {split}: conditions each demo itself, expected no {', '.join(clash)}")
        _predict_split(run, member, data, split, condition_at, out, force)
        return
    if condition_at is not None:
        raise CnmpError("--condition-at: only with --split (a split's demos to condition)")
    if out:
        check_output(out, (".h5", ".hdf5", ".csv", ".npz"), "--out")
        claim(out, PREDICTION, force)
    if plot:
        check_output(plot, (".png",), "--plot")
        claim(plot, PLOT, force)
    if sigma_lw is not None and not sigma_lw > 0:
        raise CnmpError(f"--sigma-lw {sigma_lw:g}: expected a width > 0 (inf: the plain mean)")
    done = predict_run(
        run, member, cond, cond_file, params, demo, data, steps, sigma_lw, bool(plot), warn_outside_training
    )
    written = [done.prediction.save(out, force)] if out else []  # the files first: a closed pipe loses none
    if plot:
        written.append(_plot(plot, done, cond))
    _print_prediction(done.prediction, done.predictor, steps)
    for path in written:
        console.print(f"wrote [bold]{path}[/bold]")


def _plot(path: Path, done, cond: list[str]) -> Path:
    from cnmp_cli.plot import plot_predictions
    from cnmp_cli.tasks import get_task, task_names

    spec = done.predictor.spec
    gray = done.demos.split("train") if done.demos is not None else []
    task = get_task(spec.task) if spec.task in task_names() else None
    title = f"{spec.task}: " + "; ".join(cond) if cond else spec.task
    predictions, labels, weights = [done.prediction], None, None
    probs = done.prediction.expert_probs
    if probs is not None:  # every expert's mode, the most probable first
        order = sorted(range(len(probs)), key=lambda k: -probs[k])
        predictions = [done.prediction.of_expert(k) for k in order]
        labels = [f"expert {k}: p={probs[k]:.2f}" for k in order]
        weights = [float(probs[k]) for k in order]
    conditions = [done.conditions] * len(predictions)
    plot_predictions(path, predictions, conditions, gray, task, done.truth, labels, title, weights)
    return path


def _print_prediction(prediction, predictor, steps: int) -> None:
    """Six rows of the prediction (fewer for fewer steps): t, each channel's mean ± std."""
    import numpy as np

    table = Table(title=f"prediction of {predictor.run_dir}")
    table.add_column("t")
    for c in predictor.spec.sm_channels:
        table.add_column(f"{c.name} mean ± std")
    for i in np.unique(np.linspace(0, steps - 1, 6).round().astype(int)):
        cells = []
        for c in predictor.spec.sm_channels:
            m, s = prediction.channel(c.name)
            cells.append(", ".join(f"{a:.3f}±{b:.3f}" for a, b in zip(m[i], s[i], strict=True)))
        table.add_row(f"{prediction.t[i]:.2f}", *cells)
    console.print(table)
    if prediction.expert_probs is not None:
        modes = ", ".join(f"expert {k} p={p:.2f}" for k, p in enumerate(prediction.expert_probs))
        console.print(f"modes: {modes}; the table follows expert {prediction.expert} (the most probable)")


def _predict_split(run, member, data, split, condition_at, out, force) -> None:
    """``cnmp predict RUN --split NAME``: every demo of that split, its error per channel, and their mean."""
    from cnmp_cli.outputs import ERRORS, check_output, claim
    from cnmp_cli.predict import split_errors

    if out:
        check_output(out, (".csv",), "--out")
        claim(out, ERRORS, force)
    result = split_errors(run, member, data, split, condition_at)
    written = result.save(out, force) if out else None  # the file first: a closed pipe loses none
    console.print(
        f"{split} demos of {result.dataset}, conditioned at {', '.join(f'{f:g}' for f in result.fractions)} "
        "of each: mean absolute error (user units)",
        soft_wrap=True,
    )
    table = Table()
    for column in ["demo", *result.channels, "all SM dims"]:
        table.add_column(column)
    for e in result.errors:
        table.add_row(e.demo, *(f"{e.per_channel[n]:.4g}" for n in result.channels), f"{e.overall:.4g}")
    mean, overall = result.means()
    means = [f"{mean[n]:.4g}" for n in result.channels]
    table.add_row(f"mean of {len(result.errors)}", *means, f"{overall:.4g}")
    console.print(table)
    if written:
        console.print(f"wrote [bold]{written}[/bold]")
