"""cnmp reproduce --variant: the thesis's CNMP and the default less one departure, beside the default."""

from __future__ import annotations

import json

import pytest

from cnmp_cli.config import compose_config
from cnmp_cli.experiments import merge_variant, reproduce
from cnmp_cli.experiments.report import Context
from cnmp_cli.experiments.variants import THESIS, VARIANTS, changes
from cnmp_cli.run import Run
from tests.conftest import run_cli
from tests.experiments.reports import read_results


@pytest.mark.slow
def test_the_thesis_variant_trains_the_thesis_network_and_its_figures_stand_beside_the_default(tmp_path):
    lines = []
    reproduce(["tanh-blend"], tmp_path, quick=True, log=lines.append)
    reproduce(["tanh-blend", "lever-up"], tmp_path, quick=True, log=lines.append, variant="thesis")
    default = read_results(tmp_path, "tanh-blend")
    thesis = json.loads((tmp_path / "tanh-blend/variants/thesis/seed-0/results.json").read_text())
    assert thesis["variant"] == "thesis" and default.get("variant") is None
    # every CNMP of the experiment (the LW-CNMP and the plain one) is trained with the thesis's settings
    assert set(thesis["training"]) == set(default["training"]) == {"cnmp", "lw-cnmp"}
    for label, training in thesis["training"].items():
        assert training["overrides"][-len(THESIS.overrides) :] == list(THESIS.overrides)
        config = Run(training["run"]).config
        assert config["model"]["time_init"] == 0 and config["trainer"]["beta_nll"] == 0, label
        default_config = Run(default["training"][label]["run"]).config
        assert default_config["model"]["time_init"] == 10, label  # the default's departure
    assert "--variant thesis: lever-up trains no CNMP" in " ".join(lines)
    assert not (tmp_path / "lever-up").exists()
    # the table across experiments: the thesis CNMP column is the variant's figure of the same row
    rows = json.loads((tmp_path / "tanh-blend/variants/thesis/results.json").read_text())["summary"]
    worst = next(r for r in rows if r["metric"].startswith("worst error"))
    table = (tmp_path / "README.md").read_text().splitlines()
    assert "| thesis CNMP |" in table[2]
    column = table[2].split(" | ").index("thesis CNMP")
    line = next(row for row in table if worst["metric"] in row)
    assert line.split(" | ")[column] == worst["cnmp"] != ""
    default_worst = next(r for r in default["summary"] if r["metric"] == worst["metric"])["cells"]["cnmp"]
    assert worst["per_seed"]["cnmp"]["0"] != default_worst  # another network, another figure
    ablations = (tmp_path / "tanh-blend" / "ablations.md").read_text()
    assert worst["cnmp"] in ablations and "**thesis**" in ablations and "2 CNMP trainings" in ablations
    # a variant that changes nothing of the experiment's CNMP is skipped and named so; the rest is kept
    reproduce(["tanh-blend"], tmp_path, quick=True, log=lines.append, variant="no-beta-nll")
    assert (
        "not one of its departures" in lines[-1]
        and not (tmp_path / "tanh-blend/variants/no-beta-nll").exists()
    )
    ablations = (tmp_path / "tanh-blend" / "ablations.md").read_text()
    assert "change nothing of it): no-beta-nll." in ablations and worst["cnmp"] in ablations
    assert worst["cnmp"] in (tmp_path / "README.md").read_text()
    # --summary writes the variants' reports and the ablations again from their seeds' results.json
    (tmp_path / "tanh-blend" / "ablations.md").unlink()
    variant_report = tmp_path / "tanh-blend/variants/thesis/report.md"
    variant_report.write_text(variant_report.read_text().splitlines()[0])  # its title alone
    assert run_cli("reproduce", "--summary", "--out", str(tmp_path)).returncode == 0
    assert (tmp_path / "tanh-blend" / "ablations.md").read_text() == ablations
    assert worst["cnmp"] in variant_report.read_text() and "Variant **thesis**" in variant_report.read_text()
    # a new default is not beside the variants run before it: they leave the table
    reproduce(["tanh-blend"], tmp_path, quick=True, log=lines.append)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (
        "variants" not in summary["tanh-blend"] and worst["cnmp"] not in (tmp_path / "README.md").read_text()
    )
    assert not (tmp_path / "tanh-blend" / "ablations.md").exists()


def test_a_variant_run_trains_no_model_that_is_only_a_departure(tmp_path):
    ctx = Context("obstacle2d", "", tmp_path, True, 0, print)
    assert ctx.trains_beside and ctx.reports == tmp_path / "obstacle2d"
    ctx.variant = THESIS
    assert not ctx.trains_beside and ctx.out == tmp_path / "obstacle2d/variants/thesis/seed-0"


def test_an_unknown_variant_and_a_variant_of_a_given_run_are_one_clear_error(tmp_path):
    proc = run_cli("reproduce", "tanh-blend", "--quick", "--variant", "no-such", "--out", str(tmp_path))
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr
    assert "--variant no-such: unknown, expected default or one of thesis, no-time-init" in proc.stderr
    proc = run_cli(
        "reproduce", "obstacle2d", "--variant", "thesis", "--run", str(tmp_path), "--out", str(tmp_path)
    )
    assert proc.returncode == 2 and "a variant trains its own CNMP" in proc.stderr
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize(
    "task", ["obstacle2d", "rooms", "ur10-visual", "ur10-pick-place", "ur10-containers", "tanh-blend"]
)
def test_the_thesis_variant_takes_every_task_back_to_the_thesis_network_and_loss(task):
    default, _ = compose_config([f"task={task}", "task.dataset=x.h5"])
    thesis, _ = compose_config([f"task={task}", "task.dataset=x.h5", *THESIS.overrides])
    model, trainer = thesis.model, thesis.trainer
    assert (model.hidden, model.encoder_layers, model.query_layers, model.latent) == (128, 2, 2, 128)
    assert (model.time_init, model.value_init, model.param_trend, model.prior) == (0, 0, False, "none")
    assert (model.image_head, model.experts, trainer.beta_nll, trainer.bend_noise) == ("flatten", 1, 0, 0)
    assert model.sigma_lw == default.model.sigma_lw  # §7.6's LW-CNMP is the thesis's own
    assert trainer.steps == default.trainer.steps and trainer.batch_size == default.trainer.batch_size
    assert changes(default.model_dump(), thesis.model_dump(), has_params=task == "ur10-pick-place")


def test_a_variant_changes_a_training_only_where_its_setting_acts():
    default, _ = compose_config(["task=obstacle2d", "task.dataset=x.h5"])
    plain, _ = compose_config(["task=tanh-blend", "task.dataset=x.h5"])
    for name, data_has_params, config, expected in (
        ("no-param-trend", False, default, False),  # the γ trend acts on task parameters alone
        ("no-param-trend", True, default, True),
        ("no-bend-noise", False, plain, False),  # tanh-blend has no bend noise to remove
        ("no-bend-noise", False, default, True),
        ("no-steep-units", False, default, True),
        ("no-beta-nll", False, default, False),
    ):
        varied, _ = compose_config(
            ["task=" + config.task.name, "task.dataset=x.h5", *VARIANTS[name].overrides]
        )
        assert changes(config.model_dump(), varied.model_dump(), data_has_params) is expected, name


def test_a_variant_stands_beside_a_default_of_the_same_study_only():
    lines = []
    done = {"rooms": {"section": "§7.2", "rows": [], "quick": False, "seeds": 3, "seed": 0}}
    merge_variant(
        done, "rooms", "§7.2", "thesis", {"rows": [], "quick": True, "seed": 0, "seeds": 1}, lines.append
    )
    assert "variants" not in done["rooms"] and "ran with another quick" in lines[0]
    merge_variant(done, "rooms", "§7.2", "thesis", {"rows": [], "quick": False, "seed": 0, "seeds": 3}, print)
    merge_variant(done, "rooms", "§7.2", "no-keypoints", {}, print)  # not a departure: named so, always
    assert set(done["rooms"]["variants"]) == {"thesis", "no-keypoints"}
