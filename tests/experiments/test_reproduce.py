"""cnmp reproduce end to end, and its bad inputs."""

from __future__ import annotations

import json

import pytest

from cnmp_cli.errors import CnmpError
from cnmp_cli.experiments import EXPERIMENTS, reproduce
from tests.conftest import run_cli


def test_an_unknown_experiment_is_one_clear_error(tmp_path):
    with pytest.raises(CnmpError, match="unknown experiment 'obstacle3d'"):
        reproduce(["obstacle3d"], tmp_path)
    proc = run_cli("reproduce", "obstacle3d", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "expected all or one of obstacle2d" in proc.stderr


@pytest.mark.slow
def test_reproduce_all_quick_writes_every_report_with_its_tables_and_figures(tmp_path):
    proc = run_cli("reproduce", "all", "--quick", "--out", str(tmp_path), timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = (tmp_path / "README.md").read_text()
    for name in EXPERIMENTS:
        report = (tmp_path / name / "report.md").read_text()
        assert "| --- |" in report, name
        pngs = list((tmp_path / name).glob("*.png"))
        assert pngs and all(p.stat().st_size > 10_000 for p in pngs), name
        for png in pngs:
            assert f"({png.name})" in report, (name, png.name)
        assert f"]({name}/report.md)" in summary, name
        assert json.loads((tmp_path / name / "results.json").read_text())["summary"], name
    rows = [line for line in summary.splitlines() if line.startswith("| [")]
    assert len(rows) >= len(EXPERIMENTS)
    # claims pinned at quick settings: §7.6 switching by the thesis's rule, LW-CNMP yes, plain CNMP no
    switching = json.loads((tmp_path / "tanh-blend" / "results.json").read_text())["switching"]
    lw = next(m for m in switching if m.startswith("LW"))
    assert switching[lw]["switches"] and not switching["CNMP"]["switches"]
    # §7.5: every mass change came after its episode's lift-off
    changes = json.loads((tmp_path / "ur10-containers" / "results.json").read_text())["mass_changes"]
    applied = [c for c in changes if c["applied_at_phase"] is not None]
    assert applied and all(c["applied_at_phase"] > c["lift_phase"] for c in applied)
    # §7.2: the test rooms are not the validation rooms
    rooms = tmp_path / "rooms" / "data"
    from cnmp_cli import load_demos

    valid = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "rooms-quick.h5").split("valid")}
    train = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "rooms-quick.h5").split("train")}
    test = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "test-quick.h5").demos}
    assert test and not test & (valid | train)


def test_a_corrupt_summary_is_one_clear_error_before_any_work(tmp_path):
    (tmp_path / "summary.json").write_text("{not json")
    proc = run_cli("reproduce", "tanh-blend", "--quick", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert (
        "summary.json: not a summary written by cnmp reproduce" in proc.stderr
        and "Traceback" not in proc.stderr
    )
    assert not (tmp_path / "tanh-blend").exists()


def test_the_committed_results_table_is_the_one_its_summary_json_gives(tmp_path):
    """docs/reproduce/README.md is written by `cnmp reproduce --summary` from docs/reproduce/summary.json."""
    from pathlib import Path

    docs = Path(__file__).resolve().parents[2] / "docs" / "reproduce"
    (tmp_path / "summary.json").write_bytes((docs / "summary.json").read_bytes())
    proc = run_cli("reproduce", "--summary", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "README.md").read_text() == (docs / "README.md").read_text()
    assert "| [§7.4 ur10-pick-place]" in proc.stdout
