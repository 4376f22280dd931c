"""``cnmp compare``: the CNMP against every baseline, each at its best, on the user's own demos
(``cnmp_cli.compare``)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich import box
from rich.table import Table

from cnmp_cli.commands.common import app, console


@app.command(context_settings={"allow_extra_args": False})
def compare(
    source: Path = typer.Argument(..., help="a run folder, or a demo file to train a CNMP on (data=FILE)"),
    overrides: list[str] = typer.Argument(None, help="with a file: Hydra overrides, e.g. trainer.steps=6000"),
    cond: str = typer.Option("start", "--cond", help="start, start+end, start+mid or random:N"),
    split: str | None = typer.Option(
        None, "--split", help="the demos compared on: valid or test (default: test where the file has them)"
    ),
    out: Path = typer.Option(
        Path("comparison"), "--out", help="folder for comparison.json, errors.csv, plot"
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="the random points of random:N"),
    force: bool = typer.Option(False, "--force", help="write into an --out folder that holds other files"),
) -> None:
    """Does the CNMP earn its place on your data? Its error against ProMP, DMP, GMR and the shifted mean."""
    from cnmp_cli.compare import CNMP, Conditioning
    from cnmp_cli.compare import compare as run_comparison
    from cnmp_cli.errors import CnmpError
    from cnmp_cli.outputs import COMPARISON, check_writable, claim

    Conditioning.parse(cond)  # bad options before any work
    if split not in (None, "valid", "test"):
        raise CnmpError(f"--split {split}: expected valid or test")
    if out.exists() and not out.is_dir():
        raise CnmpError(f"--out {out}: is a file, expected a folder for comparison.json, errors.csv, plot")
    if not force:
        claim(out, COMPARISON)
    check_writable(out / "comparison.json", "--out")
    comparison = run_comparison(source, cond, split, out, overrides or [], seed, log=console.print)
    written = comparison.save(out)  # the figures first: a closed pipe loses none
    from cnmp_cli.plot import plot_comparison

    written.append(
        plot_comparison(out / "overlay.png", comparison.shown, comparison.train, comparison.channels)
    )
    n, split = len(comparison.demos), comparison.split
    console.print(
        f"{n} {split} demos of {comparison.dataset}, each observed at {cond}. Error: mean |predicted - demo| "
        "over its phases and SM dims (data units), ± its 95 % t interval over the demos; baselines sized by "
        f"leave-one-out (LOO) over the {len(comparison.train)} training demos; {CNMP} / model: the "
        "geometric mean of the error ratio with its 95 % interval (below 1: the CNMP is better)."
    )
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False)
    for column in ("model", "chosen size", "LOO error", "error", f"{CNMP} better", f"{CNMP} / model"):
        table.add_column(column, justify="left" if column in ("model", "chosen size") else "right")
    for s in comparison.summaries():
        error = f"{s.mean:.3g}" + ("" if s.half_width is None else f" ± {s.half_width:.2g}")
        versus = ("", "") if s.name == CNMP else (f"{s.cnmp_wins}/{n}", _ratio(s.ratio, s.ratio_interval))
        loo = "" if s.loo_error is None else f"{s.loo_error:.3g}"
        name = f"[bold]{s.name}[/bold]" if s.name == comparison.best() else s.name
        table.add_row(name, s.setting, loo, error, *versus)
    console.print(table)
    for name, why in comparison.skipped.items():
        console.print(f"{name}: not compared ({why})")
    console.print(f"best: [bold]{comparison.best()}[/bold]")
    for path in written:
        console.print(f"wrote [bold]{path}[/bold]")


def _ratio(ratio: float, interval: tuple[float, float] | None) -> str:
    """The geometric-mean ratio with its interval; below 1 the CNMP is better."""
    return f"{ratio:.3g}" + ("" if interval is None else f" [{interval[0]:.2g}, {interval[1]:.2g}]")
