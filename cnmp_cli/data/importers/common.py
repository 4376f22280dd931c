"""The steps every importer shares, from a reader's ``Source`` to a validated file: the valid/test split,
writing, validation.

An importer reads its source into a :class:`~cnmp_cli.data.importers.source.Source`: a sequence of
``RawDemo`` whose ``streams`` are keyed by the source's own names (a topic, a column, a feature).
:func:`write_import` turns those into channels (``mapping`` and ``params`` first, defaults otherwise:
:mod:`cnmp_cli.data.importers.channels`), writes the demos through ``DemoWriter`` to a temporary file next
to ``out``, validates it with ``load_demos`` and only then renames it to ``out``. Resampling streams onto one
clock is in :mod:`cnmp_cli.data.importers.resampling`.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import DemoWriter, load_demos
from cnmp_cli.data.importers.channels import ChannelMapping, plan_channels, to_demo
from cnmp_cli.data.importers.source import RawDemo, ReadOptions, Source
from cnmp_cli.errors import CnmpError

COMMIT_EVERY_S = 30.0  # each commit copies the file; importing is not interactive


@dataclass
class ImportReport:
    """What an import wrote: the file, its demo count, and one (source name, channel, role, dim) row each."""

    path: Path
    num_demos: int
    num_valid: int
    rows: list[tuple[str, str, str, int]]
    skipped: list[str] = field(default_factory=list)
    num_test: int = 0
    notes: list[str] = field(default_factory=list)


def assign_splits(count: int, valid_fraction: float, seed: int, test_fraction: float = 0.0) -> list[str]:
    """The split of each demo: a seeded ``valid_fraction`` "valid" (at least one of two or more), then a
    seeded ``test_fraction`` "test" of the others (at least one when above 0, and one demo left to train
    on), the rest "train". The valid demos do not depend on ``test_fraction``."""
    n_valid = min(max(round(valid_fraction * count), 1), count - 1) if count >= 2 else 0
    valid = set(np.random.default_rng(seed).choice(count, size=n_valid, replace=False).tolist())
    rest = [i for i in range(count) if i not in valid]
    n_test = min(max(round(test_fraction * count), 1), len(rest) - 1) if test_fraction > 0 else 0
    if test_fraction > 0 and n_test < 1:
        raise CnmpError(
            f"test_fraction {test_fraction}: {count} demos leave none to test on besides training"
        )
    test = set(np.random.default_rng([seed, 1]).choice(rest, size=n_test, replace=False).tolist())
    return ["valid" if i in valid else "test" if i in test else "train" for i in range(count)]


def temporary_path(out: Path) -> Path:
    """Where an import writes before the rename: next to ``out``, on the same file system."""
    return out.with_name(out.name + ".importing")


def remove_leftovers(tmp: Path) -> None:
    """Remove the temporary file and the writer's own commit file."""
    for path in (tmp, tmp.with_name(tmp.name + ".tmp")):
        path.unlink(missing_ok=True)


def write_import(
    open_source: Callable[[ReadOptions], Source],
    out: str | os.PathLike,
    *,
    mapping: ChannelMapping | None,
    params: list[str] | None,
    rate_hz: float,
    split_gap_s: float | None,
    image_size: int,
    valid_fraction: float,
    seed: int,
    test_fraction: float = 0.0,
) -> ImportReport:
    """Read a source, write it to ``out`` and validate it; on any error no ``out`` (nor temporary) is left."""
    out = Path(out)
    if out.exists():
        raise CnmpError(f"{out}: exists already; choose another --out or delete it to import afresh")
    if not rate_hz > 0:
        raise CnmpError(f"--rate {rate_hz:g}: expected a positive number of samples per second")
    if split_gap_s is not None and not split_gap_s > 0:
        raise CnmpError(f"--split-gap {split_gap_s:g}: expected a positive number of seconds")
    if not 0.0 <= valid_fraction < 1.0:
        raise CnmpError(f"valid_fraction {valid_fraction}: expected a number in [0, 1)")
    if not 0.0 <= test_fraction < 1.0 or valid_fraction + test_fraction >= 1.0:
        raise CnmpError(
            f"test_fraction {test_fraction}: expected a number in [0, 1) that leaves demos to train on "
            f"beside valid_fraction {valid_fraction}"
        )
    if image_size < 1:
        raise CnmpError(f"image_size {image_size}: expected a positive number of pixels")
    params = list(params or [])
    param_names = set(params) | {k for k, (_, role) in (mapping or {}).items() if role == "param"}
    selected = frozenset(set(mapping) | param_names) if mapping else None
    options = ReadOptions(selected, frozenset(param_names), rate_hz, split_gap_s, image_size)
    source = open_source(options)
    if source.count == 0:
        raise CnmpError(f"{source.path}: holds no demonstrations")
    tmp = temporary_path(out)
    remove_leftovers(tmp)
    try:
        return _write(source, out, tmp, mapping, params, valid_fraction, seed, test_fraction)
    except BaseException:
        remove_leftovers(tmp)
        raise


def _write(
    source: Source,
    out: Path,
    tmp: Path,
    mapping: ChannelMapping | None,
    params: list[str],
    valid_fraction: float,
    seed: int,
    test_fraction: float,
) -> ImportReport:
    demos: Iterator[RawDemo] = iter(source.demos)
    first = next(demos)
    plan = plan_channels(source, first, mapping, params)
    channels = [p.channel for p in plan]
    made = assign_splits(source.count, valid_fraction, seed, test_fraction)
    count = num_valid = num_test = 0
    writer = DemoWriter(tmp, channels, source.task, source.env_args, commit_every_s=COMMIT_EVERY_S)
    try:
        for raw in itertools.chain([first], demos):
            split = raw.split or made[count]
            writer.append(to_demo(raw, first, plan, source), split)
            count += 1
            num_valid += split == "valid"
            num_test += split == "test"
    except BaseException:
        writer.abort()  # nothing more is committed; the caller removes the temporary file
        raise
    writer.close()
    load_demos(tmp)  # the reader's own validation, before the file is given its name
    os.replace(tmp, out)
    rows = [(p.source, p.channel.name, p.channel.role, p.channel.dim) for p in plan]
    if source.actions_key is not None and first.streams.get(source.actions_key) is not None:
        actions = first.streams[source.actions_key]
        rows.append((source.actions_key, "actions", "actions", int(np.prod(actions.shape[1:]))))
    return ImportReport(out, count, num_valid, rows, list(source.skipped), num_test, list(source.notes))
