"""Figures across training seeds: success counts with Wilson intervals, measured values with Student-t
intervals, verdicts counted over the seeds.

An experiment reports each figure of a seed's run as a ``Part`` (a ``Count``, a ``Mean`` or a verdict
string) or a tuple of parts (shown joined by " / "); ``combine_rows`` turns the rows of every seed into the
table's text, keeping each seed's values."""

from __future__ import annotations

import math
from dataclasses import dataclass

CONFIDENCE = 0.95  # of every interval
Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
INTERVALS = (
    "One training seed: a count k/n with its 95 % Wilson score interval over its n test episodes. Several "
    "seeds, each evaluated on the same test episodes: a rate is the mean over the seeds ± the half-width of "
    "its 95 % Student-t interval (as many degrees of freedom as seeds less one), followed by every seed's "
    "count; a measured value is the mean ± the same interval; a verdict shown alone holds for every seed; a "
    "figure that no seed changes (a baseline that does not depend on the training seed; equal to six "
    "significant digits) is shown once, a count with its Wilson interval."
)


@dataclass(frozen=True)
class Count:
    """``k`` successes out of ``n`` trials."""

    k: int
    n: int


@dataclass(frozen=True)
class Mean:
    """One seed's measured value, shown with ``digits`` decimals followed by ``unit``."""

    value: float
    digits: int = 3
    unit: str = ""


Part = Count | Mean | str  # str: a verdict ("avoids") or a fixed note ("n/a (no image input)")


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of the rate ``k / n``."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def t_interval(values: list[float]) -> tuple[float, float | None]:
    """The mean of ``values`` and the half-width of its 95 % Student-t interval (None for one value)."""
    from scipy.stats import t

    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(t.ppf(0.975, n - 1)) * sd / math.sqrt(n)


def _parts(cell) -> tuple:
    return cell if isinstance(cell, tuple) else (cell,)


def to_json(cell) -> list:
    """A cell as JSON: a list of {"count": [k, n]}, {"mean": value, "digits", "unit"} or strings."""
    out = []
    for part in _parts(cell):
        if isinstance(part, Count):
            out.append({"count": [int(part.k), int(part.n)]})
        elif isinstance(part, Mean):
            out.append({"mean": float(part.value), "digits": part.digits, "unit": part.unit})
        else:
            out.append(str(part))
    return out


def _format_one(part) -> str:
    if isinstance(part, str):
        return part
    if "count" in part:
        return f"{part['count'][0]}/{part['count'][1]}"
    return f"{part['mean']:.{part['digits']}f}{part['unit']}"


def combine(per_seed: list[list]) -> str:
    """The text of one cell from its JSON parts in every seed (each a list as ``to_json`` writes).

    One seed: a count with its Wilson interval over its trials, a value as measured, a verdict. Several
    seeds (evaluated on the same test episodes, so their counts are not pooled): a count's rate as the mean
    over the seeds ± its Student-t half-width with every seed's count, a value likewise, a verdict alone
    when every seed gives it (else how many seeds give each); a figure that no seed changes, once."""
    texts = []
    for parts in zip(*per_seed, strict=True):
        first, seeds = parts[0], len(parts)
        same = all(_same(p, first) for p in parts)
        if isinstance(first, str):
            if same:
                texts.append(first)
            else:
                kinds = sorted(set(parts), key=parts.index)
                texts.append(", ".join(f"{v} in {parts.count(v)} of {seeds} seeds" for v in kinds))
        elif "count" in first:
            k, n = first["count"]
            lo, hi = wilson(k, n)
            if seeds == 1 or same:
                texts.append(
                    f"{k}/{n} ({100 * lo:.0f}–{100 * hi:.0f} %)" + (" in every seed" if seeds > 1 else "")
                )
            else:
                mean, half = t_interval([100 * p["count"][0] / p["count"][1] for p in parts])
                counts = ", ".join(f"{p['count'][0]}/{p['count'][1]}" for p in parts)
                texts.append(f"{mean:.0f} ± {half:.0f} % ({counts})")
        else:
            mean, half = t_interval([p["mean"] for p in parts])
            digits, unit = first["digits"], first["unit"]
            shown = f"{mean:.{digits}f}{unit}"
            texts.append(shown if seeds == 1 or same else f"{shown} ± {half:.{digits}f}")
    return " / ".join(texts)


def _same(a, b) -> bool:
    """Whether two JSON parts are one figure: equal, a measured value to a relative 1e-6 or an absolute
    1e-12 (a baseline's least-squares solve may differ in its last digits from one process to the next)."""
    if isinstance(a, dict) and "mean" in a and isinstance(b, dict) and "mean" in b:
        return {**a, "mean": 0} == {**b, "mean": 0} and math.isclose(
            a["mean"], b["mean"], rel_tol=1e-6, abs_tol=1e-12
        )
    return a == b


def per_seed_text(parts: list) -> str:
    """One seed's cell as text (no interval)."""
    return " / ".join(_format_one(p) for p in parts)


def combine_rows(seeds: list[int], rows_per_seed: list[list[dict]]) -> list[dict]:
    """The summary rows across ``seeds``: each row's cells as text (``combine``) and, under ``per_seed``,
    every seed's parts. ``rows_per_seed[i]``: seed i's rows, each {"metric", "thesis", "cells": {label:
    parts}}; every seed has the same rows."""
    combined = []
    for rows in zip(*rows_per_seed, strict=True):
        first = rows[0]
        cells = {label: combine([r["cells"][label] for r in rows]) for label in first["cells"]}
        per_seed = {
            label: {str(s): r["cells"][label] for s, r in zip(seeds, rows, strict=True)} for label in cells
        }
        combined.append(
            {
                "metric": first["metric"],
                "thesis": first["thesis"],
                **cells,
                "seeds": seeds,
                "per_seed": per_seed,
            }
        )
    return combined
