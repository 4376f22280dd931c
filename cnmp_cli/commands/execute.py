"""``cnmp execute``: the closed control loop of a trained CNMP on the simulated UR10, with perturbations
(``cnmp_cli.execute``)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from cnmp_cli.commands.common import EXIT_NOT_ACHIEVED, app, console, task_args, warn_outside_training
from cnmp_cli.errors import CnmpError
from cnmp_cli.tasks import task_names


@app.command()
def execute(
    run: Path = typer.Argument(..., help="run folder (or a folder of runs: its newest)"),
    member: list[Path] = typer.Option(
        [], "--member", help="another run on the same data: predict as their ensemble; repeatable"
    ),
    task: str | None = typer.Option(
        None, "--task", help=f"{', '.join(task_names(simulated=True))} (default: the run's task)"
    ),
    cond: list[str] = typer.Option([], "--cond", help="an external goal, as for predict; repeatable"),
    params: str | None = typer.Option(None, "--params", help="task parameters, e.g. h_o=3,h_w=3"),
    perturb: list[str] = typer.Option(
        [],
        "--perturb",
        help="mass:+KG@PHASE | push:[FX,FY,FZ]@PHASE:SECONDS | "
        "obstacle:[DX,DY]@PHASE | joint:[D1,..,D6]@PHASE; repeatable",
    ),
    arg: list[str] = typer.Option([], "--arg", help="scene argument KEY=VALUE, e.g. shape=cube, mass=0.5"),
    seed: int = typer.Option(0, "--seed", help="draws the scene where --arg leaves it open"),
    halt_threshold: list[str] = typer.Option(
        [], "--halt-threshold", help="motor=X, sensor=X or CHANNEL=X (normalized units)"
    ),
    max_halt: float = typer.Option(4.0, "--max-halt", min=0, help="seconds of halt before giving up"),
    timeout: float = typer.Option(600.0, "--timeout", help="wall-clock seconds one run may take (> 0)"),
    expert_hysteresis: float = typer.Option(
        0.1, "--expert-hysteresis", min=0, max=1, help="experts: the lead in probability that switches expert"
    ),
    force: bool = typer.Option(False, "--force", help="replace an --out file of another kind"),
    condition_on: str = typer.Option("sensors", "--condition-on", help="sensors | all: what is measured now"),
    out: Path | None = typer.Option(None, "--out", help="write the rollout (HDF5)"),
    plot: Path | None = typer.Option(
        None, "--plot", help="predicted vs executed, perturbations marked (PNG)"
    ),
    render: Path | None = typer.Option(None, "--render", help="a GIF of the run"),
) -> None:
    """Close the control loop with a trained CNMP on the simulated UR10, with perturbations."""
    from cnmp_cli.execute import LoopPolicy, parse_perturbation
    from cnmp_cli.execute import execute as run_execution
    from cnmp_cli.outputs import PLOT, ROLLOUT, check_output, claim
    from cnmp_cli.predict import load_predictor, parse_condition, parse_params

    perturbations = [parse_perturbation(spec) for spec in perturb]
    predictor = load_predictor(run, member)
    goals = [parse_condition(c, predictor.spec.sm_channels) for c in cond]
    gamma = parse_params(params, predictor.spec.param_channels) if params else None
    warn_outside_training(predictor.spec, gamma)
    if out:
        check_output(out, (".h5", ".hdf5"), "--out")
        claim(out, ROLLOUT, force)
    for path, suffix, option in ((plot, ".png", "--plot"), (render, ".gif", "--render")):
        if path:
            check_output(path, (suffix,), option)
    if plot:
        claim(plot, PLOT, force)
    halt = LoopPolicy.with_thresholds(
        halt_threshold, max_halt_s=max_halt, timeout_s=timeout, expert_hysteresis=expert_hysteresis
    )
    scene = task_args(arg)
    try:
        rollout = run_execution(
            run, task, goals, gamma, perturbations, seed, scene, halt, render, predictor, condition_on
        )
    except CnmpError as exc:
        if out and getattr(exc, "rollout", None) is not None:
            exc.rollout.save(out, force)
        raise
    table = Table(title=f"execute {rollout.task} with {predictor.run_dir}")
    table.add_column("measure")
    table.add_column("value")
    for row in rollout.summary_rows():
        table.add_row(*row)
    console.print(table)
    if out:
        console.print(f"wrote [bold]{rollout.save(out, force)}[/bold]")
    if plot:
        from cnmp_cli.plot import plot_rollout

        console.print(f"wrote [bold]{plot_rollout(plot, rollout)}[/bold]")
    if render:
        console.print(f"wrote [bold]{render}[/bold]")
    if not rollout.outcome["success"]:
        raise typer.Exit(EXIT_NOT_ACHIEVED)  # the outcome is printed and the rollout saved
