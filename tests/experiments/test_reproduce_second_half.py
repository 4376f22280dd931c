"""The second half of ``cnmp reproduce --quick`` (the first is in test_reproduce.py): §7.2, §7.3, §7.5 and
chapter 3, each report checked for what it must hold and for the claims pinned at quick settings."""

from __future__ import annotations

import json

import pytest

from cnmp_cli.data.format import load_demos
from cnmp_cli.experiments.visual import MOVED
from cnmp_cli.leverup import DECODE, MIRROR
from cnmp_cli.sim.leverup import RAMP_S, TILT
from tests.experiments.reports import SIMULATED_SECOND, check_ensemble, read_results, reproduce_quick


@pytest.mark.slow
def test_reproduce_quick_of_the_second_half_writes_its_reports_with_their_tables_and_figures(tmp_path):
    rows = reproduce_quick(tmp_path, SIMULATED_SECOND)
    assert not any("CNMP training" in r for r in rows if "lever-up" in r)
    # §7.5: every mass change came after its episode's lift-off
    changes = read_results(tmp_path, "ur10-containers")["mass_changes"]
    applied = [c for c in changes if c["applied_at_phase"] is not None]
    assert applied and all(c["applied_at_phase"] > c["lift_phase"] for c in applied)
    # §7.3: a kept case's blind run touched the moved obstacle after the move, and its adapted run was run
    cases = read_results(tmp_path, "ur10-visual")["cases"]
    kept = [c for c in cases if c["kept"]]
    assert all(str(MOVED) in c["blind"]["touched_watch"] and "adapted" in c for c in kept)
    assert all(c["expert_achieves_moved"] for c in kept)  # the expert solves a kept case's moved scene
    assert all(c["expert_achieves_moved"] is None for c in cases if not c["blind"]["touched_watch"])
    assert all("adapted" not in c for c in cases if not c["kept"])
    check_ensemble(tmp_path, "ur10-visual")
    # ch. 3: shape contexts learn (far above chance for a whole-shape label), the report quotes the thesis
    lever = read_results(tmp_path, "lever-up")
    best = {
        (r["learner"], r["features"]): r["shape_acc"] for r in lever["learning_curve"] if r["fraction"] == 0.9
    }
    assert best[("MLP", "ShapeCon")] > 0.5
    report = (tmp_path / "lever-up" / "seed-0" / "report.md").read_text()
    assert lever["protocol"]["mirror"] is MIRROR  # the learners' mirror images, as the report says
    assert ("their mirror images" in report) is MIRROR
    assert lever["protocol"]["decode"] == DECODE == "edge"  # decoded as an edge, the thesis's decision beside
    assert lever["protocol"]["lift"] == {"ramp_s": RAMP_S, "tilt_rad": TILT}  # the recording's slow lift
    metrics = [row["metric"] for row in lever["summary"]]  # the headline first: the thesis's decision
    assert "on its own" in metrics[0] and "decided as 'edge'" in metrics[1] and len(metrics) == 2, metrics
    assert all(0 <= r["shape_acc_per_corner"] <= 1 for r in lever["learning_curve"])
    assert "each corner decided on its own (the thesis's)" in report
    assert "Thesis: ForcePose 76 %" in report
    # §7.2: the test rooms are not the validation rooms
    rooms = tmp_path / "rooms" / "data"
    valid = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "rooms-quick.h5").split("valid")}
    train = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "rooms-quick.h5").split("train")}
    test = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "test-quick.h5").demos}
    assert test and not test & (valid | train)
    test_set = load_demos(rooms / "test-quick.h5")  # its demos are masked test: training refuses the file
    assert len(test_set.masks["test"]) == len(test_set.demos) and not test_set.masks.get("train")
