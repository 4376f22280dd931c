"""Conditions in the user's units: ``Observation`` (SM values of some channels at a phase), parsed from
``t=0.2,x=0.2`` texts, task parameters from ``h_o=3``, and rows of a conditions file."""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnmp_cli.data.format import Channel
from cnmp_cli.errors import CnmpError

COND_GRAMMAR = "t=PHASE,CHANNEL=VALUE[,CHANNEL=[V1,V2,...]]..., e.g. t=0.2,x=0.2,y=-0.37"


@dataclass
class Observation:
    """One condition: SM values of some channels (name -> (dim,)) at phase ``t`` in [0, 1]."""

    t: float
    values: dict[str, np.ndarray]

    @classmethod
    def start_of(cls, demo, channels: list[Channel]) -> Observation:
        """A demo's first sample of ``channels``, at t = 0."""
        return cls.at(demo, channels, 0.0)

    @classmethod
    def at(cls, demo, channels: list[Channel], fraction: float) -> Observation:
        """A demo's sample of ``channels`` at ``fraction`` in [0, 1] of its length (the nearest one), at
        its phase."""
        i = demo.index_at(fraction)
        values = {c.name: np.asarray(demo.obs[c.name][i], dtype=np.float64) for c in channels}
        return cls(float(demo.phase()[i]), values)


def _split_top_level(text: str) -> list[str]:
    """Split on commas that are not inside [...]."""
    parts, depth, current = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += ch
    parts.append(current)
    return [p.strip() for p in parts if p.strip()]


def _parse_values(text: str, what: str) -> np.ndarray:
    body = text.strip()
    if body.startswith("[") and body.endswith("]"):
        body = body[1:-1]
    try:
        values = np.array([float(v) for v in re.split(r"[,\s]+", body.strip()) if v], dtype=np.float64)
    except ValueError as exc:
        raise CnmpError(f"{what}: {text!r} is not a number or a [list] of numbers") from exc
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise CnmpError(f"{what}: {text!r} must hold finite numbers")
    return values


def _assign(text: str, channels: list[Channel], what: str) -> dict[str, np.ndarray]:
    """Parse ``name=value`` pairs against ``channels``: name -> (dim,)."""
    by_name = {c.name: c for c in channels}
    values: dict[str, np.ndarray] = {}
    for part in _split_top_level(text):
        if "=" not in part:
            raise CnmpError(f"{what}: {part!r} is not NAME=VALUE; expected {COND_GRAMMAR}")
        name, raw = (s.strip() for s in part.split("=", 1))
        if name in values:
            raise CnmpError(f"{what}: {name} is given twice")
        if name not in by_name:
            raise CnmpError(f"{what}: unknown channel {name!r}, expected one of {', '.join(by_name)}")
        vals = _parse_values(raw, f"{what}: {name}")
        if vals.size != by_name[name].dim:
            raise CnmpError(f"{what}: {name} has {vals.size} values, expected {by_name[name].dim}")
        values[name] = vals
    return values


def parse_condition(text: str, channels: list[Channel]) -> Observation:
    """``"t=0.2,x=0.2,y=-0.37"`` -> Observation. Raises CnmpError naming the bad part and the grammar."""
    where = f"--cond {text}"
    pairs = _split_top_level(text)
    t_parts = [p for p in pairs if p.split("=", 1)[0].strip() == "t"]
    if len(t_parts) != 1:
        raise CnmpError(f"{where}: needs exactly one t=PHASE; expected {COND_GRAMMAR}")
    t = float(_parse_values(t_parts[0].split("=", 1)[1], f"{where}: t")[0])
    if not 0.0 <= t <= 1.0:
        raise CnmpError(f"{where}: t={t} is outside [0, 1] (t is the phase of the movement)")
    rest = ",".join(p for p in pairs if p not in t_parts)
    values = _assign(rest, channels, where)
    if not values:
        raise CnmpError(f"{where}: names no channel; expected {COND_GRAMMAR}")
    return Observation(t, values)


def parse_params(text: str, channels: list[Channel]) -> np.ndarray:
    """``"h_o=3,h_w=3"`` -> gamma (P,), every param channel given."""
    values = _assign(text, channels, f"--params {text}")
    missing = [c.name for c in channels if c.name not in values]
    if missing:
        raise CnmpError(f"--params {text}: missing {', '.join(missing)}")
    return np.concatenate([values[c.name] for c in channels]).astype(np.float32)


def read_conditions(path: str | Path, channels: list[Channel]) -> list[Observation]:
    """A CSV with a header ``t,<channel>[_i]...`` (empty cells are unobserved), one condition per row."""
    path = Path(path)
    if not path.exists():
        raise CnmpError(f"--cond-file {path}: no such file")
    if path.is_dir():
        raise CnmpError(f"--cond-file {path}: is a folder, expected a CSV file t,<channel>,...")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            rows, header = list(reader), reader.fieldnames or []
    except (UnicodeDecodeError, csv.Error) as exc:
        raise CnmpError(f"--cond-file {path}: not a CSV text file ({exc})") from None
    columns = {c.name: [c.name] if c.dim == 1 else [f"{c.name}_{k}" for k in range(c.dim)] for c in channels}
    known = {"t"} | {k for keys in columns.values() for k in keys}
    unknown = [k for k in header if k not in known]  # the header first: a typo is named, not its channel
    if unknown:
        raise CnmpError(
            f"{path}: unknown column {unknown[0]!r}, expected t and {', '.join(sorted(known - {'t'}))}"
        )
    out = []
    for i, row in enumerate(rows, start=2):
        pairs = [f"t={row.get('t', '')}"]
        for name, keys in columns.items():
            cells = [(row.get(k) or "").strip() for k in keys]
            if all(cells):
                pairs.append(f"{name}=[{','.join(cells)}]")
            elif any(cells):
                raise CnmpError(f"{path}:{i}: channel {name} is partly given, expected all of {keys} or none")
        try:
            out.append(parse_condition(",".join(pairs), channels))
        except CnmpError as exc:
            raise CnmpError(f"{path}:{i}: {exc}") from exc
    if not out:
        raise CnmpError(f"--cond-file {path}: holds no conditions")
    return out
