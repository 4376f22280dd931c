"""``cnmp train``: a CNMP from a demonstration file and a composed config (``cnmp_cli.train``); a sweep or
distributed training in other processes (``cnmp_cli.launch``)."""

from __future__ import annotations

from pathlib import Path

import typer

from cnmp_cli.commands.common import app, console, progress_bar, say


@app.command(context_settings={"allow_extra_args": False})
def train(
    overrides: list[str] = typer.Argument(None, help="Hydra overrides, e.g. task=rooms model.hidden=256"),
    config_dir: Path | None = typer.Option(None, "--config-dir", help="a config folder instead of conf/"),
    nproc: int = typer.Option(
        1, "--nproc", min=1, help="processes of DistributedDataParallel training (torchrun; gloo or nccl)"
    ),
    multirun: bool = typer.Option(
        False, "-m", "--multirun", help="a Hydra sweep: one training per point, e.g. -m model.hidden=64,128"
    ),
) -> None:
    """Train a CNMP; writes runs/<task>/<stamp>/ with config, metrics and checkpoints."""
    from cnmp_cli.config import compose_config
    from cnmp_cli.launch import launch_distributed, launch_sweep
    from cnmp_cli.train import TrainingInterrupted
    from cnmp_cli.train import train as train_model

    overrides = overrides or []
    if multirun:
        raise typer.Exit(launch_sweep(overrides, config_dir, log=console.print))
    if nproc > 1:
        raise typer.Exit(launch_distributed(overrides, config_dir, nproc))
    cfg, raw = compose_config(overrides, config_dir)
    with progress_bar() as progress:
        bar = progress.add_task(f"train {cfg.task.name}", total=cfg.trainer.steps, info="")

        def on_progress(step: int, steps: int, loss: float, val: float) -> None:
            progress.update(bar, completed=step, total=steps, info=f"loss {loss:.3f}  val_mae {val:.4f}")

        try:
            result = train_model(cfg, raw, overrides, on_progress, log=console.print)
        except TrainingInterrupted as exc:
            say(str(exc))
            raise typer.Exit(exc.exit_code) from None
    stopped = (
        f" (stopped at step {result.steps} by trainer.patience)" if result.steps < cfg.trainer.steps else ""
    )
    console.print(
        f"best val_mae [bold]{result.best_val_mae:.4f}[/bold] at {result.best_at}{stopped}, "
        f"{result.wall_s:.1f} s; run: [bold]{result.run_dir}[/bold]"
    )
