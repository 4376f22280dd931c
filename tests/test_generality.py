"""The development suite (``cnmp_cli.bench.demo_sets``) and ``cnmp bench generality`` at quick settings."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

from cnmp_cli import run as run_folder
from cnmp_cli.bench.demo_sets import (
    DEVIATION,
    NOISE,
    SPLIT_STREAMS,
    SYNTHETIC,
    TEST,
    VALID,
    write_recorded,
    write_synthetic,
)
from cnmp_cli.bench.generality import (
    CONDITIONINGS,
    QUICK_OVERRIDES,
    QUICK_SETS,
    REFERENCE,
    SHIFTED,
    pair_figures,
    steps_run,
    train_unit,
)
from cnmp_cli.compare import CNMP
from cnmp_cli.data.format import DemoWriter, load_demos
from tests.conftest import run_cli
from tests.experiments.reports import unsourced_numbers


def test_every_set_is_made_with_its_splits_the_same_from_its_seed_and_of_its_own_character(tmp_path):
    assert len(SYNTHETIC) >= 12 and len({s.name for s in SYNTHETIC}) == len(SYNTHETIC)
    dims, lengths = set(), set()
    for spec in SYNTHETIC:
        demos = load_demos(write_synthetic(spec, tmp_path / "a" / f"{spec.name}.h5"))
        again = load_demos(write_synthetic(spec, tmp_path / "b" / f"{spec.name}.h5"))
        sizes = {k: len(v) for k, v in demos.masks.items()}
        assert sizes == {"train": spec.train, "valid": VALID, "test": TEST}, spec.name
        for d, e in zip(demos.demos, again.demos, strict=True):
            assert all(np.array_equal(d.obs[k], e.obs[k]) for k in d.obs), spec.name
        paths = [d.sm(demos.sm_channels) for d in demos.demos]
        assert all(np.all(np.isfinite(p)) for p in paths)
        same = [len(p) == len(paths[0]) and np.allclose(paths[0], p) for p in paths[1:]]
        assert not all(same), spec.name  # the demos differ
        dims.add(paths[0].shape[1])
        lengths |= {len(p) for p in paths}
    assert {1, 2, 3, 7} <= dims and len(lengths) > 1  # 1 to 7 dims; a set of varying length
    assert {s.train for s in SYNTHETIC} >= {3, 6, 10}


def test_every_synthetic_demo_deviates_from_its_family_smoothly_as_a_person_would(tmp_path):
    for spec in SYNTHETIC:
        demos = load_demos(write_synthetic(spec, tmp_path / f"{spec.name}.h5"))
        key = sum(map(ord, spec.name))
        for i, demo in enumerate(demos.split("test")[:3]):
            t, clean, _ = spec.draw(np.random.default_rng([0, key, SPLIT_STREAMS["test"], i]))
            for name, values in clean.items():
                if name == "force":  # a sensor reads its value as drawn
                    assert np.allclose(demo.obs[name], values), spec.name
                    continue
                deviation = demo.obs[name] - values
                assert 0.2 * DEVIATION < deviation.std() < 3 * DEVIATION, (spec.name, name)
                smooth = np.convolve(deviation[:, 0], np.ones(9) / 9, mode="valid")
                assert np.std(deviation[4:-4, 0] - smooth) < 3 * NOISE, spec.name  # mostly smooth


def test_a_recorded_set_is_the_recording_with_each_motor_channel_varied_and_resumes_as_it_is(tmp_path):
    path = write_recorded("tanh-blend", tmp_path / "tanh-blend.h5")
    varied, recorded = load_demos(path), load_demos(tmp_path / "tanh-blend.recorded.h5")
    assert varied.masks == recorded.masks and len(varied.demos) == len(recorded.demos) == 25
    assert varied.task["name"] == "tanh-blend" and varied.task["suite_variation"]["noise"] == NOISE
    deviations = [v.obs["y"] - r.obs["y"] for v, r in zip(varied.demos, recorded.demos, strict=True)]
    assert 0.2 * DEVIATION < np.std(np.concatenate(deviations)) < 3 * DEVIATION
    assert len({round(float(d.mean()), 6) for d in deviations}) == len(deviations)  # each demo its own
    # interrupted after 7 demos and resumed: the same file (each demo varied from its own stream)
    split_of = {name: split for split, names in varied.masks.items() for name in names}
    (tmp_path / "b").mkdir()
    shutil.copy(tmp_path / "tanh-blend.recorded.h5", tmp_path / "b")
    with DemoWriter(tmp_path / "b" / "tanh-blend.h5", varied.channels, varied.task, varied.env_args) as w:
        for demo in varied.demos[:7]:
            w.append(demo, split_of[demo.name])
    again = load_demos(write_recorded("tanh-blend", tmp_path / "b" / "tanh-blend.h5"))
    assert again.masks == varied.masks
    assert all(np.array_equal(a.obs["y"], v.obs["y"]) for a, v in zip(again.demos, varied.demos, strict=True))


def test_the_figures_of_a_pair_are_its_cases_pooled():
    cases = [
        {"set": "a", "cond": "start", "seed": 0, "errors": {CNMP: 1.0, SHIFTED: 2.0, "ProMP": 0.5}},
        {"set": "a", "cond": "start", "seed": 0, "errors": {CNMP: 1.0, SHIFTED: 0.5, "ProMP": 4.0}},
    ]
    (pair,) = pair_figures(cases)
    assert pair["wins_shifted"] == 1 and pair["cases"] == 2
    assert pair["ratio_shifted"] == pytest.approx(1.0 / 1.25)
    assert pair["best_baseline"] == SHIFTED  # mean 1.25 against ProMP's 2.25
    assert pair["ratio_best_baseline"] == pytest.approx(1.0 / 1.25)
    assert pair["geo_ratio_best_per_case"] == pytest.approx(np.sqrt((1.0 / 0.5) * (1.0 / 0.5)))
    for case, error in zip(cases, (0.1, 3.0), strict=True):  # the thesis's network: a model, not a baseline
        case["errors"][REFERENCE] = error
    (same,) = pair_figures(cases)
    assert same == pair | {"mean": same["mean"]} and same["mean"][REFERENCE] == pytest.approx(1.55)
    (theirs,) = pair_figures(cases, REFERENCE)
    assert theirs["wins_shifted"] == 1 and theirs["ratio_shifted"] == pytest.approx(1.55 / 1.25)
    assert theirs["geo_ratio_best_per_case"] == pytest.approx(np.sqrt((0.1 / 0.5) * (3.0 / 0.5)))


@pytest.mark.slow
def test_bench_generality_quick_writes_its_table_from_every_case_and_reuses_its_complete_runs(tmp_path):
    proc = run_cli("bench", "generality", "--quick", "--seeds", "1", "--out", str(tmp_path), timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((tmp_path / "generality.json").read_text())
    report = (tmp_path / "generality.md").read_text()
    for split, count in (("valid", VALID), ("test", TEST)):
        pairs = results["pairs"][split]
        assert [(p["set"], p["cond"]) for p in pairs] == [(s, c) for s in QUICK_SETS for c in CONDITIONINGS]
        cases = [c for c in results["cases"] if c["split"] == split]
        assert len(cases) == len(QUICK_SETS) * len(CONDITIONINGS) * count
        assert pairs == pair_figures(cases)
        overall = results["overall"][split]["pairs_better"]["per_seed"][0]
        assert overall == np.mean([p["ratio_shifted"] < 1 for p in pairs])
        theirs = pair_figures(cases, REFERENCE)
        assert results["overall_reference"][split]["ratio_shifted"]["per_seed"][0] == pytest.approx(
            np.exp(np.mean(np.log([p["ratio_shifted"] for p in theirs])))
        )
    test = results["pairs"]["test"]
    # a family that is the shifted mean's own model: the shifted mean is off by the demos' own deviations
    offsets = next(p for p in test if p["set"] == "start-offsets" and p["cond"] == "start")
    assert offsets["mean"][SHIFTED] < 2 * DEVIATION
    mine = [
        c["errors"]
        for c in results["cases"]
        if (c["set"], c["cond"], c["split"]) == ("start-offsets", "start", "test")
    ]
    assert offsets["wins_shifted"] == sum(e[CNMP] < e[SHIFTED] for e in mine) and offsets["cases"] == TEST
    # the task parameter reaches the baselines that read it
    assert {"linear fit", "contextual ProMP"} <= set(
        next(p for p in test if p["set"] == "goal-parameter")["mean"]
    )
    assert unsourced_numbers(report, results) == []
    # the thesis's network beside the defaults: its own runs, without the prior and without early stop
    folder = tmp_path / "generality"
    for label, prior, patience in (("seed", "shifted", 10), ("thesis", "none", None)):
        run = run_folder.Run(run_folder.find_run(folder / "runs" / QUICK_SETS[0] / f"{label}-0" / "runs"))
        assert (run.config["model"]["prior"], run.config["trainer"]["patience"]) == (prior, patience), label
    assert REFERENCE in report and all(REFERENCE in c["errors"] for c in results["cases"])
    assert any(c["errors"][REFERENCE] != c["errors"][CNMP] for c in results["cases"])
    # trained again: a complete run with the same overrides is taken as it is, another one trained
    unit = (QUICK_SETS[0], folder / "data" / f"{QUICK_SETS[0]}.h5", 0)
    run, _ = train_unit(unit, folder, QUICK_OVERRIDES)
    made = (run / "model.safetensors").stat().st_mtime_ns
    assert (
        train_unit(unit, folder, QUICK_OVERRIDES)[0] == run
        and (run / "model.safetensors").stat().st_mtime_ns == made
    )
    other, _ = train_unit(unit, folder, ["trainer.steps=100", "trainer.val_every=50"])
    assert other != run and steps_run(other) == 100
    # the same overrides on a file made again from another seed: trained again, not taken
    unit[1].unlink()
    write_synthetic(next(s for s in SYNTHETIC if s.name == QUICK_SETS[0]), unit[1], seed=1)
    again, _ = train_unit(unit, folder, QUICK_OVERRIDES)
    assert again != run
    # a run whose config.yaml lacks a key added since (its default: what a run did before) is taken; one
    # trained under other packaged defaults than today's is trained again
    config = again / "config.yaml"
    raw = yaml.safe_load(config.read_text())
    del raw["model"]["start_at_prior"]
    config.write_text(yaml.safe_dump(raw))
    assert train_unit(unit, folder, QUICK_OVERRIDES)[0] == again
    raw["model"]["prior"] = "mean"
    config.write_text(yaml.safe_dump(raw))
    assert train_unit(unit, folder, QUICK_OVERRIDES)[0] != again
