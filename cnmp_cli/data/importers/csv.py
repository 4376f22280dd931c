"""A folder of CSV files, one demonstration each (in file-name order).

Header ``t,<channel>,...`` or ``t,<channel>_0,<channel>_1,...``: numbered columns form one stream of that
many dims (``pos_0,pos_1`` -> ``pos``, dim 2). ``t`` is kept as it is, in seconds.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from cnmp_cli.data.importers.source import RawDemo, ReadOptions, Source
from cnmp_cli.errors import CnmpError

NUMBERED = re.compile(r"^(.+)_(\d+)$")


def open_csv_folder(path: Path, options: ReadOptions) -> Source:
    """The CSV files of folder ``path`` as a source of column groups, (N, dim) each."""
    del options  # every column is read; the selection happens in the channel plan
    if not path.is_dir():
        raise CnmpError(f"{path}: not a folder, expected a folder with one CSV file per demo")
    files = sorted(p for p in path.glob("*.csv") if p.is_file())  # a folder named x.csv is not a file
    if not files:
        raise CnmpError(f"{path}: no .csv files, expected one CSV file per demo")
    return Source(
        path=path,
        word="column",
        count=len(files),
        demos=read_files(files),
        task={"name": f"csv:{path.name}", "source": str(path)},
    )


def check_header(path: Path, row: list[str] | None) -> list[str]:
    """The column names of ``path`` from its first ``row``; the first must be ``t``."""
    if not row:
        raise CnmpError(f"{path}: empty, expected a header t,<channel>,...")
    names = [c.strip() for c in row]
    if names[0] != "t":
        raise CnmpError(f"{path}: first column is {names[0]!r}, expected t (seconds)")
    if len(set(names)) != len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise CnmpError(f"{path}: column {twice!r} appears twice in the header")
    return names


def column_groups(path: Path, names: list[str]) -> dict[str, list[int]]:
    """{stream name: column indices} for the columns after ``t``: ``x_0, x_1`` group into ``x``."""
    numbered: dict[str, dict[int, int]] = {}
    plain: dict[str, int] = {}
    for i, name in enumerate(names[1:], start=1):
        match = NUMBERED.match(name)
        if match:
            numbered.setdefault(match.group(1), {})[int(match.group(2))] = i
        else:
            plain[name] = i
    groups = {name: [i] for name, i in plain.items()}
    for base, by_index in numbered.items():
        if base in plain:
            raise CnmpError(
                f"{path}: column {base!r} and numbered columns {base}_<i> both exist, expected one"
            )
        if sorted(by_index) != list(range(len(by_index))):
            found = ", ".join(f"{base}_{k}" for k in sorted(by_index))
            raise CnmpError(f"{path}: columns {found}: expected {base}_0 .. {base}_{len(by_index) - 1}")
        groups[base] = [by_index[k] for k in range(len(by_index))]
    return dict(sorted(groups.items(), key=lambda item: item[1][0]))  # in header order


def read_files(files: list[Path]) -> Iterator[RawDemo]:
    for path in files:
        names, table = read_table(path)
        groups = column_groups(path, names)
        streams = {name: table[:, cols] for name, cols in groups.items()}
        yield RawDemo(label=str(path), t=table[:, 0], streams=streams, scene={"file": path.name})


def read_table(path: Path) -> tuple[list[str], np.ndarray]:
    """The header of ``path`` and its cells as (N, columns) float64, checked: numbers, not ragged, finite,
    t strictly increasing."""
    rows: list[list[float]] = []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(_text_lines(path, fh))
        names = check_header(path, next(reader, None))
        for cells in reader:
            if not cells or all(not c.strip() for c in cells):
                continue
            line = reader.line_num
            if len(cells) != len(names):
                raise CnmpError(
                    f"{path}: row {line} has {len(cells)} cells, expected {len(names)} like the header"
                )
            values = []
            for name, cell in zip(names, cells, strict=True):
                try:
                    value = float(cell)
                except ValueError:
                    raise CnmpError(
                        f"{path}: row {line}, column {name!r}: {cell!r} is not a number"
                    ) from None
                if not np.isfinite(value):
                    raise CnmpError(
                        f"{path}: row {line}, column {name!r}: {cell.strip()}, expected a finite number"
                    )
                values.append(value)
            if rows and values[0] <= rows[-1][0]:
                raise CnmpError(
                    f"{path}: row {line}, column 't': {values[0]} is not after {rows[-1][0]}, "
                    "expected strictly increasing times"
                )
            rows.append(values)
    if len(rows) < 2:
        raise CnmpError(f"{path}: {len(rows)} data rows, expected at least 2")
    return names, np.asarray(rows, dtype=np.float64)


def _text_lines(path: Path, fh) -> Iterator[str]:
    """The lines of ``fh``, or one error line when the file is not UTF-8 text (a binary file)."""
    try:
        yield from fh
    except UnicodeDecodeError as exc:
        raise CnmpError(f"{path}: not a CSV text file (byte {exc.start} is not UTF-8 text)") from None
