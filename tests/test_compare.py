"""``cnmp compare``: the shifted-mean baseline, baselines sized by leave-one-out, and the command end to end
on a CSV-imported file (its CNMP trained with the packaged defaults, then compared again as a run)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from cnmp_cli.baselines import ShiftedMeanBaseline
from cnmp_cli.compare import BEST_BASELINE, CNMP, Conditioning
from cnmp_cli.compare.sizing import FAMILIES, Demos, size
from cnmp_cli.data.importers import import_demos
from cnmp_cli.errors import CnmpError
from cnmp_cli.outputs import COMPARISON, PLOT, kind_of
from tests.conftest import run_cli

T = np.linspace(0.0, 1.0, 101)


def shape(t: np.ndarray) -> np.ndarray:
    """One 2-D shape (N, 2): a bump in y over a ramp in x."""
    return np.stack([t, np.sin(np.pi * t) + 0.3 * np.sin(3 * np.pi * t)], axis=1)


def test_the_shifted_mean_puts_the_mean_demo_through_the_observed_points_and_back_to_it_at_the_end():
    offsets = np.array([[-0.2, 0.1], [0.2, -0.1], [0.0, 0.3], [0.0, -0.3]])
    demos = [shape(T) + o * (1 - T)[:, None] for o in offsets]  # the mean demo is shape(T)
    model = ShiftedMeanBaseline([T] * 4, demos)
    new = np.array([0.5, -0.4])
    start = (0.0, new, np.ones(2))
    predicted = model.predict([start], T)
    np.testing.assert_allclose(predicted, shape(T) + new * (1 - T)[:, None], atol=1e-9)
    # observed at the start and the end: offsets linear between them
    end = (1.0, shape(T)[-1] + np.array([0.1, 0.2]), np.ones(2))
    predicted = model.predict([start, end], T)
    expected = shape(T) + new * (1 - T)[:, None] + np.array([0.1, 0.2]) * T[:, None]
    np.testing.assert_allclose(predicted, expected, atol=1e-9)
    # a point inside: offsets constant before it, linear to 0 at the end; an unobserved dim keeps the mean
    mid = (0.5, shape(np.array([0.5]))[0] + np.array([0.0, 0.4]), np.array([0.0, 1.0]))
    predicted = model.predict([mid], T)
    np.testing.assert_allclose(predicted[:, 0], shape(T)[:, 0], atol=1e-9)
    np.testing.assert_allclose(
        predicted[:, 1], shape(T)[:, 1] + 0.4 * np.minimum(1.0, 2 * (1 - T)), atol=1e-9
    )


def _view(count: int, seed: int = 0) -> Demos:
    """Demos of a wiggly shape whose amplitude varies: a few basis functions cannot follow it."""
    rng = np.random.default_rng(seed)
    paths = [np.stack([T, a * np.sin(6 * np.pi * T)], axis=1) for a in rng.uniform(0.5, 1.5, count)]
    return Demos([T] * count, paths, None)


def _start(view: Demos):
    return lambda i: ([(0.0, view.paths[i][0], np.ones(2)), (0.25, view.paths[i][25], np.ones(2))], T)


def test_leave_one_out_chooses_the_basis_that_predicts_held_out_demos_best():
    view = _view(6)
    promp = next(f for f in FAMILIES if f.name == "ProMP")
    sized = size(promp, view, _start(view))
    errors = dict(zip((s["basis"] for s in sized.tried), sized.loo_errors, strict=True))
    assert sized.setting["basis"] == min(errors, key=errors.get)
    assert sized.setting["basis"] >= 20 and errors[5] > 3 * errors[sized.setting["basis"]]
    # the error of a held-out demo, recomputed by hand for the chosen basis
    fold = promp.fit(view.without(2), sized.setting)
    conditions, t = _start(view)(2)
    held_out = np.abs(fold(conditions, t, None) - view.paths[2]).mean()
    manual = [
        np.abs(promp.fit(view.without(i), sized.setting)(_start(view)(i)[0], T, None) - view.paths[i]).mean()
        for i in range(6)
    ]
    assert manual[2] == pytest.approx(held_out)
    assert errors[sized.setting["basis"]] == pytest.approx(np.mean(manual))
    # too few demos to hold one out: the default setting, and no errors
    few = size(promp, _view(2), _start(_view(2)))
    assert few.setting == promp.settings[0] and few.loo_errors is None


def test_a_conditioning_is_parsed_or_refused_in_one_line():
    assert Conditioning.parse("start+mid").fractions == (0.0, 0.5)
    random = Conditioning.parse("random:3")
    assert random.at(0, 0, 4) == random.at(0, 0, 4) != random.at(0, 0, 5) and len(random.at(0, 0, 4)) == 3
    for bad in ("middle", "random:0", "random:x", "random:101"):
        with pytest.raises(CnmpError, match=f"--cond {bad}: expected start, start"):
            Conditioning.parse(bad)


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory):
    """12 CSV demos of one shape scaled by a goal parameter (a column), imported with valid and test
    splits."""
    root = tmp_path_factory.mktemp("compare")
    rng = np.random.default_rng(0)
    (root / "csv").mkdir()
    for i, goal in enumerate(rng.uniform(-1.0, 1.0, 12)):
        y = goal * np.sin(np.pi * T[::2]) + 0.1 * rng.normal() * (1 - T[::2])
        rows = [[f"{t:.4f}", f"{t:.5f}", f"{v:.5f}", f"{goal:.4f}"] for t, v in zip(T[::2], y, strict=True)]
        with (root / "csv" / f"d{i}.csv").open("w", newline="") as fh:
            csv.writer(fh).writerows([["t", "pos_0", "pos_1", "goal"], *rows])
    import_demos(
        "csv", root / "csv", root / "demos.h5", params=["goal"], valid_fraction=0.25, test_fraction=0.25
    )
    return root / "demos.h5"


@pytest.mark.slow
def test_compare_trains_on_a_file_sizes_every_baseline_and_compares_again_as_the_run(csv_file, tmp_path):
    out = tmp_path / "cmp"
    args = ["--cond", "start+mid", "--split", "test", "--out", str(out)]
    proc = run_cli("compare", str(csv_file), "trainer.steps=1500", *args, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = json.loads((out / "comparison.json").read_text())
    assert kind_of(out) == COMPARISON and kind_of(out / "overlay.png") == PLOT
    models = {m["name"]: m for m in found["models"]}
    every = {CNMP, "shifted mean", "ProMP", "DMP", "GMR", "linear fit", "contextual ProMP", BEST_BASELINE}
    assert set(models) == every
    assert found["split"] == "test" and len(found["demos"]) == 3 and found["train_demos"] == 6
    # the chosen size is the lowest leave-one-out error of those tried
    for name, sized in found["baselines"].items():
        if len(sized["tried"]) > 1:
            best = min(sized["tried"], key=lambda tried: tried["loo_error"])
            assert sized["setting"] == best["setting"], name
    # a family linear in the goal and the start: the contextual ProMP nearly exact, the CNMP far better
    # than the shifted mean (which cannot scale the shape)
    assert models["contextual ProMP"]["mean"] < 1e-3
    assert models[CNMP]["mean"] < 0.5 * models["shifted mean"]["mean"]
    with (out / "errors.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["demo"] for r in rows] == found["demos"]
    assert np.mean([float(r[CNMP]) for r in rows]) == pytest.approx(models[CNMP]["mean"])
    assert "best:" in proc.stdout and "shifted mean" in proc.stdout
    # the run it trained, compared again into the same folder: the same errors
    again = run_cli("compare", str(out / "runs"), *args, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    with (out / "errors.csv").open() as fh:
        assert list(csv.DictReader(fh)) == rows


def test_a_file_of_one_training_demo_is_one_error_before_any_training(tmp_path):
    from cnmp_cli.compare import compare

    (tmp_path / "csv").mkdir()
    for i in range(2):
        rows = [[f"{t:.3f}", f"{t:.3f}", f"{i + np.sin(t):.4f}"] for t in T[::10]]
        with (tmp_path / "csv" / f"d{i}.csv").open("w", newline="") as fh:
            csv.writer(fh).writerows([["t", "pos_0", "pos_1"], *rows])
    import_demos("csv", tmp_path / "csv", tmp_path / "two.h5", valid_fraction=0.5)
    with pytest.raises(CnmpError, match="two.h5: 1 training demo, expected at least 2 to fit the baselines"):
        compare(tmp_path / "two.h5", out=tmp_path / "cmp")
    assert not (tmp_path / "cmp").exists()  # nothing written, nothing trained
