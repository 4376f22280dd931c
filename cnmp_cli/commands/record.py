"""``cnmp record``: a task's demonstrations into an HDF5 file (``cnmp_cli.record``)."""

from __future__ import annotations

from pathlib import Path

import typer

from cnmp_cli.commands.common import app, console, progress_bar, say, task_args
from cnmp_cli.tasks import LEVER_UP, task_names


@app.command()
def record(
    task: str = typer.Argument(..., help=", ".join(task_names() + [LEVER_UP])),
    n_demos: int | None = typer.Option(
        None, "--n-demos", min=0, help="training demos (task default if unset; 0 only with --n-test)"
    ),
    n_valid: int | None = typer.Option(None, "--n-valid", min=0, help="validation demos (task default)"),
    n_test: int = typer.Option(
        0, "--n-test", help="test demos under /mask/test, never trained or validated on (default 0)"
    ),
    steps: int | None = typer.Option(None, "--steps", min=2, help="samples per demo (task default)"),
    seed: int = typer.Option(0, "--seed"),
    out: Path | None = typer.Option(None, "--out", help="HDF5 file (default datasets/<task>.h5)"),
    arg: list[str] = typer.Option([], "--arg", help="generator argument KEY=VALUE, repeatable"),
    commit_every: float = typer.Option(1.0, "--commit-every", min=0, help="seconds between commits to disk"),
    render: Path | None = typer.Option(None, "--render", help="write a GIF of the first demo (ur10-* tasks)"),
    n_shapes: int = typer.Option(100, "--n-shapes", min=1, help="lever-up only: random shapes to simulate"),
    force: bool = typer.Option(False, "--force", help="replace an --out file that is not a demo file"),
    workers: str = typer.Option(
        "1", "--workers", help="worker processes making demos (N >= 1, or 'auto' for the cores)"
    ),
    backend: str = typer.Option("loky", "--backend", help="where workers run: loky (local) or ray"),
) -> None:
    """Record demonstrations of a task into an HDF5 file (an interrupted run resumes when repeated).

    ``lever-up`` (thesis ch. 3) records lever-up experiments on random prisms instead of demos."""
    from cnmp_cli.record import record as record_demos

    out = out or Path("datasets") / f"{task}.h5"
    with progress_bar() as progress:
        bar = progress.add_task(f"record {task}", total=None, info="")
        try:
            report = record_demos(
                task, out, n_demos, n_valid, steps, seed, task_args(arg),
                lambda done, total: progress.update(bar, completed=done, total=total),
                commit_every, render, n_shapes, force, workers, backend, n_test,
            )  # fmt: skip
        except KeyboardInterrupt:
            say(f"interrupted; {out} holds the complete demos; run the same command to resume")
            raise typer.Exit(130) from None
    rate = report.recorded / report.seconds if report.seconds > 0 else 0.0
    console.print(
        f"wrote [bold]{report.path}[/bold]: {report.recorded} {report.unit} in {report.seconds:.1f} s "
        f"({rate:.2f} {report.unit}/s); expert succeeded {report.successes}/{report.attempts} before retries"
    )
    if report.render:
        console.print(f"wrote [bold]{report.render}[/bold]")
