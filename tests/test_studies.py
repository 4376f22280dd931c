"""The lab's one-off investigations (``studies/``): each one's imports resolve against the library and its
command line parses (``--help``), so that a change of the library that breaks a study shows here; the
example CSVs the README imports are made and import."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

from cnmp_cli import load_demos
from cnmp_cli.data.importers import import_demos

STUDIES = Path(__file__).resolve().parent.parent / "studies"
SCRIPTS = sorted(p for p in STUDIES.rglob("*.py") if p.parent.name != "examples" and p.stem != "__init__")


def _module(script: Path) -> str:
    return ".".join(script.relative_to(STUDIES.parent).with_suffix("").parts)


def test_every_study_is_found():
    assert len(SCRIPTS) >= 15 and all(p.parent.parent == STUDIES for p in SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS, ids=[str(p.relative_to(STUDIES)) for p in SCRIPTS])
def test_a_study_imports_and_parses_its_arguments(script, monkeypatch, capsys):
    """``python -m studies.<experiment>.<script> --help``, in this process."""
    if "argparse" not in script.read_text():
        runpy.run_module(_module(script), run_name="study")  # its imports and definitions, not its main
        return
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    with pytest.raises(SystemExit) as stopped:
        runpy.run_module(_module(script), run_name="__main__")
    assert stopped.value.code == 0 and "usage:" in capsys.readouterr().out


def test_the_example_csvs_are_made_and_import_as_six_demos(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["make_csvs.py", str(tmp_path / "csv")])
    runpy.run_module("studies.examples.make_csvs", run_name="__main__")
    report = import_demos("csv", tmp_path / "csv", tmp_path / "mine.h5")
    assert report.num_demos == 6 and len(load_demos(tmp_path / "mine.h5").demos) == 6
