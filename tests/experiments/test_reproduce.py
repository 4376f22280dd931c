"""cnmp reproduce end to end, and its bad inputs."""

from __future__ import annotations

import json
import shutil

import pytest

from cnmp_cli.data.format import load_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.experiments import EXPERIMENTS, reproduce
from cnmp_cli.experiments.obstacle2d import VALIDATION_SEED
from cnmp_cli.experiments.report import QUICK_MEMBERS
from cnmp_cli.experiments.stats import combine_rows
from cnmp_cli.run import Run
from tests.conftest import run_cli
from tests.experiments.reports import (
    SIMULATED_FIRST,
    SIMULATED_SECOND,
    check_ensemble,
    read_results,
    reproduce_quick,
    unsourced_numbers,
)


def test_an_unknown_experiment_is_one_clear_error(tmp_path):
    with pytest.raises(CnmpError, match="unknown experiment 'obstacle3d'"):
        reproduce(["obstacle3d"], tmp_path)
    proc = run_cli("reproduce", "obstacle3d", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "expected all or one of obstacle2d" in proc.stderr


def test_a_number_that_no_result_gives_is_found_and_one_that_a_result_gives_is_not():
    results = {"error_m": 0.0123, "rate": 0.84, "note": "halted at phase 0.376"}
    report = "error 1.2 cm, 84 % avoided, halted at 0.376, see §7.5 and Figure 7.13 ([a](seed-0/f_7.png))"
    report += ", data `/tmp/pytest-85/lu.h5`"
    assert unsourced_numbers(report, results) == []
    assert unsourced_numbers(report + ", and 0.91 typed in", results) == ["0.91"]


@pytest.mark.slow
def test_reproduce_quick_of_the_first_half_writes_its_reports_with_their_tables_and_figures(tmp_path):
    rows = reproduce_quick(tmp_path, SIMULATED_FIRST)
    # the run time counts every CNMP trained: an ensemble's members, the experts beside §7.1's CNMP
    assert all(f"1 seed, {QUICK_MEMBERS} CNMP trainings" in r for r in rows if "ur10-pick-place" in r)
    assert all("1 seed, 2 CNMP trainings" in r for r in rows if "obstacle2d" in r)
    # §7.1's experts column keeps its run's final weights: validated once, at its last step
    experts = Run(read_results(tmp_path, "obstacle2d")["training"]["experts"]["run"])
    assert experts.config["trainer"]["val_every"] == experts.config["trainer"]["steps"] == 1500
    assert json.loads((experts.path / "model.json").read_text())["info"]["step"] == 1500
    # §7.1: each random-conditions test row after its validation row, its conditions from another stream
    obstacle = read_results(tmp_path, "obstacle2d")
    kinds = [row["metric"].split(":")[0] for row in obstacle["summary"]]
    assert kinds[1:] == ["valid", "test", "valid", "test"], kinds
    assert (
        obstacle["random_valid_conditions"]["seed"]
        == VALIDATION_SEED
        != obstacle["random_conditions"]["seed"]
    )
    assert obstacle["random_valid_conditions"]["n"] == 3 * obstacle["random_conditions"]["n"]
    # claims pinned at quick settings: §7.6 switching by the thesis's rule, LW-CNMP yes, plain CNMP no
    switching = read_results(tmp_path, "tanh-blend")["switching"]
    lw = next(m for m in switching if m.startswith("LW"))
    assert switching[lw]["switches"] and not switching["CNMP"]["switches"]
    check_ensemble(tmp_path, "ur10-pick-place")
    # §7.4: the expert's demos at the table's settings and inside the range are test demos too
    for file in ("ground-truth", "inside-ground-truth"):
        truth = load_demos(tmp_path / "ur10-pick-place" / "data" / f"{file}-quick.h5")
        assert len(truth.split("test")) == len(truth.demos) > 0 and not truth.masks.get("train"), file


def test_the_two_halves_of_the_quick_reproduction_are_every_experiment():
    assert sorted(SIMULATED_FIRST + SIMULATED_SECOND) == sorted(EXPERIMENTS)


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
    variants = sorted(docs.glob("*/variants/*/report.md")) + sorted(
        docs.glob("*/variants/*/seed-*/report.md")
    )
    for report in reports + variants:
        results = json.loads((report.parent / "results.json").read_text())
        assert unsourced_numbers(report.read_text(), results) == [], report
    for ablations in sorted(docs.glob("*/ablations.md")):  # the default's figures and its variants'
        sources = [
            ablations.parent / "results.json",
            *sorted(ablations.parent.glob("variants/*/results.json")),
        ]
        summary = json.loads((docs / "summary.json").read_text())[ablations.parent.name]
        results = {str(f): json.loads(f.read_text()) for f in sources} | {"summary": summary}
        assert unsourced_numbers(ablations.read_text(), results) == [], ablations


def test_reproducing_obstacle2d_on_a_given_run_evaluates_that_run_alone(tmp_path, trained_run):
    """``--run``: the report evaluates the user's run and trains nothing else (no experts column)."""
    reproduce(["obstacle2d"], tmp_path, quick=True, log=lambda *_: None, run=trained_run.run_dir)
    results = json.loads((tmp_path / "obstacle2d" / "seed-0" / "results.json").read_text())
    assert set(results["training"]) == {"cnmp"} and results["training"]["cnmp"]["given"]
    assert results["protocol"]["experts"] is None and "experts" not in results["random"]
    assert {"CNMP", "ProMP", "GMR"} <= set(results["random"])
    report = (tmp_path / "obstacle2d" / "seed-0" / "report.md").read_text()
    assert "| experts |" not in report and "*experts*" not in report and "| CNMP |" in report
