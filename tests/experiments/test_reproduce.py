"""cnmp reproduce end to end, and its bad inputs."""

from __future__ import annotations

import json
import math
import re
import shutil

import numpy as np
import pytest

from cnmp_cli.errors import CnmpError
from cnmp_cli.experiments import EXPERIMENTS, reproduce
from cnmp_cli.experiments.report import QUICK_MEMBERS
from cnmp_cli.experiments.stats import combine_rows
from cnmp_cli.experiments.visual import MOVED
from cnmp_cli.leverup import DECODE, MIRROR
from cnmp_cli.sim.leverup import RAMP_S, TILT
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
        report, seed_report = ((tmp_path / name / d / "report.md").read_text() for d in ("", "seed-0"))
        assert "| --- |" in report and "| --- |" in seed_report, name
        pngs = list((tmp_path / name / "seed-0").glob("*.png"))
        assert pngs and all(p.stat().st_size > 10_000 for p in pngs), name
        for png in pngs:  # the seed's report shows its figures, the report across seeds the first seed's
            assert f"({png.name})" in seed_report and f"(seed-0/{png.name})" in report, (name, png.name)
        assert f"]({name}/report.md)" in summary, name
        across = json.loads((tmp_path / name / "results.json").read_text())
        assert across["seeds"] == [0] and across["summary"], name
        assert across["summary"] == combine_rows([0], [read_results(tmp_path, name)["summary"]]), name
        # every number of a report comes from its results.json
        assert unsourced_numbers(seed_report, read_results(tmp_path, name)) == [], name
        assert unsourced_numbers(report, across) == [], name
    rows = [line for line in summary.splitlines() if line.startswith("| [")]
    assert len(rows) >= len(EXPERIMENTS)
    # the run time counts every CNMP trained: an ensemble's members, the experts beside §7.1's CNMP
    assert all(f"1 seed, {QUICK_MEMBERS} CNMP trainings" in r for r in rows if "ur10-pick-place" in r)
    assert all("1 seed, 2 CNMP trainings" in r for r in rows if "obstacle2d" in r)
    assert not any("CNMP training" in r for r in rows if "lever-up" in r)
    # claims pinned at quick settings: §7.6 switching by the thesis's rule, LW-CNMP yes, plain CNMP no
    switching = read_results(tmp_path, "tanh-blend")["switching"]
    lw = next(m for m in switching if m.startswith("LW"))
    assert switching[lw]["switches"] and not switching["CNMP"]["switches"]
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
    # §7.3 and §7.4: the CNMP is an ensemble, member k trained with the training seed + 1000 k
    for name in ("ur10-visual", "ur10-pick-place"):
        training = read_results(tmp_path, name)["training"]
        assert {"cnmp", "cnmp-member-1"} <= set(training), name
        assert "trainer.seed=1000" in training["cnmp-member-1"]["overrides"], name
        # --quick trains QUICK_MEMBERS of them; the protocol and the report say how many
        assert read_results(tmp_path, name)["protocol"]["cnmp_members"] == len(training) == QUICK_MEMBERS
        report = (tmp_path / name / "seed-0" / "report.md").read_text()
        assert f"ensemble of {QUICK_MEMBERS} CNMPs (this training seed s and s + 1000, predicting" in report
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
    metrics = {row["metric"] for row in lever["summary"]}
    assert any("decided as 'edge'" in m for m in metrics) and any("on its own" in m for m in metrics), metrics
    assert all(0 <= r["shape_acc_per_corner"] <= 1 for r in lever["learning_curve"])
    assert "each corner decided on its own (the thesis's)" in report
    assert "Thesis: ForcePose 76 %" in report
    # §7.2: the test rooms are not the validation rooms
    rooms = tmp_path / "rooms" / "data"
    from cnmp_cli import load_demos

    valid = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "rooms-quick.h5").split("valid")}
    train = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "rooms-quick.h5").split("train")}
    test = {json.dumps(d.scene["room"]) for d in load_demos(rooms / "test-quick.h5").demos}
    assert test and not test & (valid | train)
    test_set = load_demos(rooms / "test-quick.h5")  # its demos are masked test: training refuses the file
    assert len(test_set.masks["test"]) == len(test_set.demos) and not test_set.masks.get("train")
    # §7.4: the expert's demos at the table's settings and inside the range are test demos too
    for file in ("ground-truth", "inside-ground-truth"):
        truth = load_demos(tmp_path / "ur10-pick-place" / "data" / f"{file}-quick.h5")
        assert len(truth.split("test")) == len(truth.demos) > 0 and not truth.masks.get("train"), file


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


def test_a_number_that_no_result_gives_is_found_and_one_that_a_result_gives_is_not():
    results = {"error_m": 0.0123, "rate": 0.84, "note": "halted at phase 0.376"}
    report = "error 1.2 cm, 84 % avoided, halted at 0.376, see §7.5 and Figure 7.13 ([a](seed-0/f_7.png))"
    report += ", data `/tmp/pytest-85/lu.h5`"
    assert unsourced_numbers(report, results) == []
    assert unsourced_numbers(report + ", and 0.91 typed in", results) == ["0.91"]


def read_results(out, name: str, seed: int = 0) -> dict:
    """The results.json of ``name``'s training seed ``seed`` in the reproduction ``out``."""
    return json.loads((out / name / f"seed-{seed}" / "results.json").read_text())


def test_seeds_train_one_model_each_on_the_same_data_and_report_every_figure_across_them(
    tanh_blend_seeds, tmp_path
):
    shutil.copytree(tanh_blend_seeds, tmp_path, dirs_exist_ok=True)  # the --summary below edits it
    seeds = [read_results(tmp_path, "tanh-blend", s) for s in (4, 5, 6)]
    assert [r["train_seed"] for r in seeds] == [4, 5, 6] and all(r["seed"] == 4 for r in seeds)
    runs = [r["training"]["lw-cnmp"]["run"] for r in seeds]
    maes = [r["training"]["lw-cnmp"]["best_val_mae"] for r in seeds]
    assert len(set(runs)) == 3 and len(set(maes)) == 3  # three trainings, three seeds
    across = json.loads((tmp_path / "tanh-blend" / "results.json").read_text())
    assert across["seeds"] == [4, 5, 6]
    assert across["summary"] == combine_rows([4, 5, 6], [r["summary"] for r in seeds])
    assert across["protocol"] == seeds[0]["protocol"] and across["protocol"]["steepness"] > 0
    worst = next(row for row in across["summary"] if row["metric"].startswith("worst error"))
    values = [worst["per_seed"]["cnmp"][s][0]["mean"] for s in ("4", "5", "6")]
    assert worst["cnmp"].startswith(f"{sum(values) / 3:.3f} ± ")  # the mean and its interval
    report = (tmp_path / "tanh-blend" / "report.md").read_text()
    assert "[seed 5](seed-5/report.md)" in report and worst["cnmp"] in report
    assert "3 seeds" in (tmp_path / "README.md").read_text()
    # --summary writes the reports across seeds again from the seeds' results.json alone
    seed_file = tmp_path / "tanh-blend" / "seed-5" / "results.json"
    edited = json.loads(seed_file.read_text())
    cell = next(r for r in edited["summary"] if r["metric"].startswith("worst error"))["cells"]["cnmp"]
    cell[0]["mean"] = 0.5
    seed_file.write_text(json.dumps(edited))
    assert run_cli("reproduce", "--summary", "--out", str(tmp_path)).returncode == 0
    rewritten = json.loads((tmp_path / "tanh-blend" / "results.json").read_text())
    worst = next(row for row in rewritten["summary"] if row["metric"].startswith("worst error"))
    assert worst["cnmp"].startswith(f"{(values[0] + 0.5 + values[2]) / 3:.3f} ± ")
    assert worst["cnmp"] in (tmp_path / "tanh-blend" / "report.md").read_text()
    assert worst["cnmp"] in (tmp_path / "README.md").read_text()
    # seeds run under other settings are not one study: one line naming the folder and the seed
    edited["protocol"]["steepness"] += 1
    seed_file.write_text(json.dumps(edited))
    proc = run_cli("reproduce", "--summary", "--out", str(tmp_path))
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert "seed(s) 5 ran under another protocol than seed 4" in proc.stderr and "tanh-blend" in proc.stderr
    del edited["protocol"]  # a seed without one: said so, not "another protocol"
    seed_file.write_text(json.dumps(edited))
    proc = run_cli("reproduce", "--summary", "--out", str(tmp_path))
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "seed(s) 5 record no protocol in results.json" in proc.stderr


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


def test_every_number_of_the_committed_reports_comes_from_their_results_json():
    from pathlib import Path

    docs = Path(__file__).resolve().parents[2] / "docs" / "reproduce"
    reports = sorted(docs.glob("*/report.md")) + sorted(docs.glob("*/seed-*/report.md"))
    assert len(reports) >= 2 * len(EXPERIMENTS)
    for report in reports:
        results = json.loads((report.parent / "results.json").read_text())
        assert unsourced_numbers(report.read_text(), results) == [], report


def test_reproducing_obstacle2d_on_a_given_run_evaluates_that_run_alone(tmp_path, trained_run):
    """``--run``: the report evaluates the user's run and trains nothing else (no experts column)."""
    reproduce(["obstacle2d"], tmp_path, quick=True, log=lambda *_: None, run=trained_run.run_dir)
    results = json.loads((tmp_path / "obstacle2d" / "seed-0" / "results.json").read_text())
    assert set(results["training"]) == {"cnmp"} and results["training"]["cnmp"]["given"]
    assert results["protocol"]["experts"] is None and "experts" not in results["random"]
    assert {"CNMP", "ProMP", "GMR"} <= set(results["random"])
    report = (tmp_path / "obstacle2d" / "seed-0" / "report.md").read_text()
    assert "| experts |" not in report and "*experts*" not in report and "| CNMP |" in report
