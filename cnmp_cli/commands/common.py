"""What every command shares: the Typer app, the consoles, the progress bar and the small parsers."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cnmp_cli.errors import CnmpError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Conditional Neural Movement Primitives: record -> train -> predict.",
)
console = Console()
err_console = Console(stderr=True)
EXIT_NOT_ACHIEVED = 1  # execute: the task was not achieved (the outcome printed, the rollout saved)


def say(message: str) -> None:
    """One line on stderr, printed as it is (no markup, no wrapping)."""
    err_console.print(message, markup=False, highlight=False, soft_wrap=True)


def progress_bar() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
    )


def warn_outside_training(spec, gamma) -> None:
    """One warning line when --params lie outside what the model was trained on (it extrapolates)."""
    outside = spec.outside_training(gamma) if gamma is not None else []
    if outside:
        say(f"warning: --params {', '.join(outside)}: outside the training range, the model extrapolates")


def task_args(items: list[str]) -> dict:
    """``--arg KEY=VALUE`` items as {key: YAML value}."""
    import yaml

    args = {}
    for item in items:
        if "=" not in item:
            raise CnmpError(f"--arg {item}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        if key in args:
            raise CnmpError(f"--arg {item}: {key} is given twice")
        try:
            args[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise CnmpError(f"--arg {item}: not a value ({str(exc).splitlines()[0]})") from None
    return args
