"""What the tests of ``cnmp reproduce`` share: a quick reproduction of some experiments checked for what
every report must hold, and the check that each number of a report comes from its results."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from cnmp_cli.experiments.stats import combine_rows
from tests.conftest import run_cli

# the quick reproduction runs in two test files, so that their halves run side by side; together, all
SIMULATED_FIRST = ("obstacle2d", "ur10-pick-place", "tanh-blend")
SIMULATED_SECOND = ("rooms", "ur10-visual", "ur10-containers", "lever-up")


def reproduce_quick(out: Path, names: tuple[str, ...]) -> list[str]:
    """``cnmp reproduce NAMES --quick`` into ``out``, checked for what every report holds (tables, figures
    shown where they are written, a summary row, every number from its results.json): the summary rows."""
    proc = run_cli("reproduce", *names, "--quick", "--out", str(out), timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = (out / "README.md").read_text()
    for name in names:
        report, seed_report = ((out / name / d / "report.md").read_text() for d in ("", "seed-0"))
        assert "| --- |" in report and "| --- |" in seed_report, name
        pngs = list((out / name / "seed-0").glob("*.png"))
        assert pngs and all(p.stat().st_size > 10_000 for p in pngs), name
        for png in pngs:  # the seed's report shows its figures, the report across seeds the first seed's
            assert f"({png.name})" in seed_report and f"(seed-0/{png.name})" in report, (name, png.name)
        assert f"]({name}/report.md)" in summary, name
        across = json.loads((out / name / "results.json").read_text())
        assert across["seeds"] == [0] and across["summary"], name
        assert across["summary"] == combine_rows([0], [read_results(out, name)["summary"]]), name
        # every number of a report comes from its results.json
        assert unsourced_numbers(seed_report, read_results(out, name)) == [], name
        assert unsourced_numbers(report, across) == [], name
    rows = [line for line in summary.splitlines() if line.startswith("| [")]
    assert len(rows) >= len(names)  # an experiment may give several rows
    return rows


NUMBER = re.compile(r"(?<![\w.§])-?\d+(?:\.\d+)?(?!\w)")
LABELS = re.compile(
    r"(§|Figures?|Fig\.|Tables?|[Cc]hapter|ch\.)\s*\d+(\.\d+)?(\s*(,|-|–|and)\s*\d+(\.\d+)?)*"
)
SCALES = (1.0, 100.0, 180.0 / math.pi)  # as stored, in percent or centimetres, in degrees


def stored_numbers(value, out: list[float]) -> list[float]:
    """Every number in a results.json value: its numbers, and the numbers inside its strings and keys."""
    if isinstance(value, bool) or value is None:
        return out
    if isinstance(value, int | float):
        out.append(float(value))
    elif isinstance(value, str):
        out += [float(m) for m in re.findall(r"-?\d+(?:\.\d+)?", value)]
    elif isinstance(value, dict):
        for k, v in value.items():
            stored_numbers(k, out)
            stored_numbers(v, out)
    elif isinstance(value, list):
        for v in value:
            stored_numbers(v, out)
    return out


def unsourced_numbers(report: str, results: dict) -> list[str]:
    """The numbers of ``report`` that no number of ``results`` gives at the precision shown (as stored,
    times 100 for percent and centimetres, or in degrees); section and figure labels, link targets and
    file paths in code spans aside."""
    text = re.sub(r"`[^`]*/[^`]*`", "", re.sub(r"\]\([^)]*\)", "]", report))  # link targets, file paths
    text = LABELS.sub("", text)
    stored = np.array(stored_numbers(results, []))
    missing = []
    for match in NUMBER.finditer(text):
        shown = match.group(0)
        digits = len(shown.split(".")[1]) if "." in shown else 0
        x = abs(float(shown))
        half = 0.5 * 10.0**-digits + 1e-9  # what rounding to the shown digits can hide
        if not any(np.any(np.abs(np.abs(stored) * f - x) <= half) for f in SCALES):
            missing.append(shown)
    return missing


def read_results(out, name: str, seed: int = 0) -> dict:
    """The results.json of ``name``'s training seed ``seed`` in the reproduction ``out``."""
    return json.loads((out / name / f"seed-{seed}" / "results.json").read_text())


def check_ensemble(out: Path, name: str) -> None:
    """§7.3 and §7.4: the CNMP is an ensemble, member k trained with the training seed + 1000 k; --quick
    trains QUICK_MEMBERS of them, and the protocol and the report say how many."""
    from cnmp_cli.experiments.report import QUICK_MEMBERS

    training = read_results(out, name)["training"]
    assert {"cnmp", "cnmp-member-1"} <= set(training), name
    assert "trainer.seed=1000" in training["cnmp-member-1"]["overrides"], name
    assert read_results(out, name)["protocol"]["cnmp_members"] == len(training) == QUICK_MEMBERS
    report = (out / name / "seed-0" / "report.md").read_text()
    assert f"ensemble of {QUICK_MEMBERS} CNMPs (this training seed s and s + 1000, predicting" in report
