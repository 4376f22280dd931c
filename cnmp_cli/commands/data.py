"""``cnmp inspect``, ``cnmp import`` and ``cnmp export-data``: demonstration files, read, brought in from
another ecosystem and written out to one (``cnmp_cli.data``)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from cnmp_cli.commands.common import app, console, say

SHOWN_DEMOS = 20  # inspect lists this many demos, then counts the rest


@app.command()
def inspect(file: Path = typer.Argument(..., help="HDF5 demonstration file")) -> None:
    """Show a file's channels, demos, lengths, value ranges, params and masks."""
    import numpy as np

    from cnmp_cli.data.format import load_demos

    demos = load_demos(file)
    summary = demos.summary()
    head = Table(title=f"{file}  ({len(demos.demos)} demos, task {demos.task.get('name', '?')})")
    for col in ("channel", "role", "dim", "min", "max"):
        head.add_column(col)
    for c, low, high in summary.ranges:
        shown = ("", "") if low is None else (f"{low:.4g}", f"{high:.4g}")
        head.add_row(c.name, c.role, str(c.shape or c.dim), *shown)
    console.print(head)
    table = Table(title="demos")
    for col in ("demo", "mask", "samples", "t (s)", "params", "actions"):
        table.add_column(col)
    for d in summary.demos[:SHOWN_DEMOS]:
        params = np.array2string(d.params, precision=3) if d.params is not None else ""
        actions = str(d.action_dim) if d.action_dim is not None else ""
        table.add_row(d.name, d.mask, str(d.samples), f"{d.t[0]:.3g}..{d.t[1]:.3g}", params, actions)
    console.print(table)
    if len(summary.demos) > SHOWN_DEMOS:
        console.print(f"... and {len(summary.demos) - SHOWN_DEMOS} more demos")
    console.print("masks: " + ", ".join(f"{k} ({n})" for k, n in summary.masks.items()))


@app.command("import")
def import_data(
    kind: str = typer.Argument(..., help="lerobot | rosbag | csv | robomimic"),
    source: Path = typer.Argument(
        ..., help="a LeRobot v3 folder, a ROS 2 bag folder / ROS 1 .bag, a folder of CSVs"
    ),
    out: Path = typer.Option(..., "--out", help="the demonstration file to write, e.g. datasets/NAME.h5"),
    mapping: list[str] = typer.Option(
        [], "--map", help="TOPIC_OR_COLUMN=CHANNEL[:ROLE] (motor, sensor, param, image); repeatable"
    ),
    params: list[str] = typer.Option([], "--params", help="a column or episode key whose value is gamma"),
    rate: float = typer.Option(30.0, "--rate", help="rosbag: the common clock (Hz) streams are resampled to"),
    split_gap: float | None = typer.Option(None, "--split-gap", help="rosbag: a gap (s) that starts a demo"),
    image_size: int = typer.Option(32, "--image-size", min=8, help="side of image channels (pixels)"),
    valid_fraction: float = typer.Option(0.2, "--valid-fraction", min=0, max=0.9, help="demos masked valid"),
    test_fraction: float = typer.Option(
        0.0, "--test-fraction", help="demos masked test: never trained or validated on (default 0)"
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="the valid and test splits"),
) -> None:
    """Import your own demonstrations (LeRobot, ROS bags / MCAP, CSV, robomimic) into a demo file."""
    from cnmp_cli.data.importers import import_demos, parse_mapping
    from cnmp_cli.errors import require_extra
    from cnmp_cli.outputs import check_output

    if kind in ("rosbag", "lerobot"):
        require_extra("import", f"cnmp import {kind}")
    check_output(out, (".h5", ".hdf5"), "--out")  # the demo file is HDF5, whatever the source was
    report = import_demos(
        kind,
        source,
        out,
        mapping=parse_mapping(mapping) if mapping else None,
        params=params or None,
        rate_hz=rate,
        split_gap_s=split_gap,
        image_size=image_size,
        valid_fraction=valid_fraction,
        seed=seed,
        test_fraction=test_fraction,
    )
    table = Table(title=f"{source} -> {report.path}")
    for col in ("source", "channel", "role", "dim"):
        table.add_column(col)
    for name, channel, role, dim in report.rows:
        table.add_row(name, channel, role, str(dim))
    console.print(table)
    for line in report.skipped:
        console.print(f"skipped: {line}")
    for line in report.notes:
        say(f"note: {line}")
    console.print(
        f"wrote [bold]{report.path}[/bold]: {report.num_demos} demos ({report.num_valid} valid, "
        f"{report.num_test} test)"
    )
    inspect(report.path)


@app.command("export-data")
def export_data(
    file: Path = typer.Argument(..., help="a demonstration file"),
    to: str = typer.Option("lerobot", "--to", help="lerobot"),
    out: Path = typer.Argument(..., help="the folder to write"),
    fps: float | None = typer.Option(None, "--fps", help="frames per second (default: the demos' rate)"),
) -> None:
    """Write a demonstration file in another ecosystem's format (a LeRobot v3 dataset folder)."""
    from cnmp_cli.data.exporters import export_demos
    from cnmp_cli.errors import require_extra

    require_extra("import", "cnmp export-data")

    console.print(f"wrote [bold]{export_demos(to, file, out, fps=fps)}[/bold]")
