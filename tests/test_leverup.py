"""Thesis ch. 3: the lever-up simulation, the shape-context descriptor and the support classifiers."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from cnmp_cli import CnmpError
from cnmp_cli.leverup import (
    NEAR_TIE,
    BlockScaler,
    Shape,
    Supports,
    cases_right,
    centroid,
    classifiers,
    features,
    force_points,
    force_pose,
    load_lever_up,
    mirrored,
    pivot_supports,
    random_polygon,
    record_lever_up,
    records_this_lift,
    shape_accuracy,
    shape_context,
    type_halves,
)
from cnmp_cli.sim.leverup import LeverUpWorld

from .conftest import run_cli


def _turn(points: np.ndarray, angle: float, scale: float, shift) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return scale * points @ np.array([[c, s], [-s, c]]) + np.asarray(shift)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_descriptor_does_not_change_when_the_shape_turns_grows_or_moves(seed):
    corners = random_polygon(np.random.default_rng(seed))
    moved = _turn(corners, 0.7 + seed, 2.5, [1.0, -3.0])
    a, b = shape_context(corners), shape_context(moved)
    assert a.shape == (len(corners), 200) and np.allclose(a.sum(1), 1.0)
    assert np.abs(a - b).sum(1).max() < 0.011  # at most one of 200 contour points flips a bin edge
    point = 0.3 * corners[0] + 0.7 * corners[1]
    assert np.allclose(
        force_pose(corners, point), force_pose(moved, _turn(point[None], 0.7 + seed, 2.5, [1.0, -3.0])[0])
    )
    other = random_polygon(np.random.default_rng(seed + 10), n_corners=len(corners))
    assert np.abs(shape_context(other) - a).sum() > 0.5  # and it does tell shapes apart


def test_a_square_levered_at_the_middle_of_an_edge_rests_on_the_opposite_edge():
    world = LeverUpWorld()
    try:
        square = np.array([[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]])
        world.set_shape(square, centroid(square))
        assert world.lever_up(np.array([0.0, 0.2])).tolist() == [False, False, True, True]
        assert world.lever_up(np.array([-0.2, 0.0])).tolist() == [True, False, False, True]
    finally:
        world.close()


def test_a_slow_lift_turns_the_prism_about_the_edge_that_needs_the_least_force():
    rng = np.random.default_rng([5, 11])  # a pentagon that a fast lift (2 s ramp) tips off the rule 6 times
    corners = random_polygon(rng, n_corners=5)
    points, _ = force_points(rng, corners)
    rule = [pivot_supports(corners, point) for point in points]
    clear = [margin >= NEAR_TIE for _, margin in rule]  # not a near tie: the next edge needs 5 % more force
    world = LeverUpWorld()
    try:
        world.set_shape(corners, centroid(corners))
        slow = [np.array_equal(world.lever_up(pt), edge) for pt, (edge, _) in zip(points, rule, strict=True)]
        fast = [np.array_equal(world.lever_up(pt, 2.0), e) for pt, (e, _) in zip(points, rule, strict=True)]
    finally:
        world.close()
    assert sum(clear) >= 20
    assert all(agrees for agrees, c in zip(slow, clear, strict=True) if c)  # quasi-static: the rule's edge
    assert sum(not a for a, c in zip(fast, clear, strict=True) if c) >= 3  # the slow ramp is what does it
    square = np.array([[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]])
    edge, margin = pivot_supports(square, np.array([0.0, 0.2]))
    assert edge.tolist() == [False, False, True, True] and margin == pytest.approx(1.0)  # 1/2 against 1/1


def test_a_lever_up_gives_the_same_supports_whatever_lever_ups_came_before_it():
    rng = np.random.default_rng([0, 2])  # a shape whose 15th lever-up once changed with the 14 before it
    corners = random_polygon(rng)
    points, _ = force_points(rng, corners)
    world = LeverUpWorld()
    try:
        world.set_shape(corners, centroid(corners))
        after_others = [world.lever_up(point) for point in points[:15]][-1]
        world.set_shape(corners, centroid(corners))
        alone = world.lever_up(points[14])
    finally:
        world.close()
    assert after_others.tolist() == alone.tolist()


def test_a_small_dataset_round_trips_and_a_broken_one_is_refused(tmp_path):
    path, _ = record_lever_up(tmp_path / "lu.h5", n_shapes=3, seed=4)
    shapes = load_lever_up(path)
    assert len(shapes) == 3
    for i, s in enumerate(shapes):
        assert np.allclose(s.corners, random_polygon(np.random.default_rng([4, i])))
        assert s.labels.shape == (5 * len(s.corners), len(s.corners)) and s.labels.any(axis=1).all()
    with h5py.File(path, "a") as f:
        del f["shapes/shape_1/labels"]
    with pytest.raises(CnmpError, match="missing"):
        load_lever_up(path)


def test_the_shape_context_is_scaled_as_one_block_and_the_force_pose_per_column():
    rng = np.random.default_rng(0)
    pose = rng.normal([0.3, -2.0], [0.1, 5.0], size=(500, 2))
    context = rng.dirichlet(np.full(20, 0.05), size=500)  # histograms: most bins rarely filled
    x = np.hstack([pose, context])
    scaled = BlockScaler().fit(x[:400]).transform(x)
    assert np.allclose(scaled[:400, :2].mean(0), 0, atol=1e-9) and np.allclose(scaled[:400, :2].std(0), 1)
    block = scaled[:400, 2:]
    assert abs(block.mean()) < 1e-9 and abs(block.std() - 1) < 1e-9  # the block as a whole: mean 0, std 1
    ratio = (x[:, 2:] - x[:400, 2:].mean()) / (scaled[:, 2:] + 1e-300)
    assert np.allclose(ratio, ratio[0, 0])  # one mean and one factor for every bin: no rare bin blown up
    assert np.array_equal(
        BlockScaler().fit_transform(x[:, :2]), BlockScaler().fit(x[:, :2]).transform(x[:, :2])
    )
    from sklearn.preprocessing import StandardScaler

    for learner in ("MLP", "SVM"):  # the default scales by block; "per-feature" each column
        assert type(classifiers(0)[learner][0]) is BlockScaler
        assert type(classifiers(0, scaling="per-feature")[learner][0]) is StandardScaler
    with pytest.raises(ValueError, match="scaling 'bins'"):
        classifiers(0, scaling="bins")


def test_the_learning_curve_passes_its_scaling_to_the_learners(tmp_path, monkeypatch):
    from cnmp_cli.leverup import evaluation, learners

    path, _ = record_lever_up(tmp_path / "lu.h5", n_shapes=4, seed=4)
    asked = []
    real = learners.classifiers

    def recording(seed=0, mlp=None, scaling=None):
        asked.append(scaling)
        return real(seed, {"max_iter": 5}, scaling)

    monkeypatch.setattr(learners, "classifiers", recording)
    evaluation.learning_curve(load_lever_up(path), [0.5], scaling="per-feature")
    assert asked and set(asked) == {"per-feature"}


def test_shape_level_accuracy_needs_every_corner_of_a_case_right():
    truth = np.array([1, 1, 0, 0, 1, 0])
    pred = np.array([1, 1, 0, 0, 0, 0])
    groups = np.array([0, 0, 0, 1, 1, 1])
    assert shape_accuracy(pred, truth, groups) == 0.5
    assert cases_right(pred, truth, groups).tolist() == [True, False]


def test_the_type_matrix_tests_on_the_remaining_polygons_never_on_its_training_shapes(tmp_path):
    path, _ = record_lever_up(tmp_path / "lu.h5", n_shapes=12, seed=3)
    shapes = load_lever_up(path)
    halves = type_halves(shapes, seed=5)
    assert sorted(halves) == sorted({len(s.corners) for s in shapes})
    for k, (train, held_out) in halves.items():
        assert train and all(len(s.corners) == k for s in train + held_out)
        assert not {id(s) for s in train} & {id(s) for s in held_out}  # the diagonal's test shapes
        assert len(train) + len(held_out) == sum(len(s.corners) == k for s in shapes)
    assert [len(h[0]) for h in halves.values()] == [len(h[0]) for h in type_halves(shapes, seed=5).values()]


def test_record_lever_up_on_the_cli_writes_the_file_and_a_missing_file_is_one_error(tmp_path):
    out = tmp_path / "lu.h5"
    proc = run_cli("record", "lever-up", "--n-shapes", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert len(load_lever_up(out)) == 2
    missing = run_cli("lever-up", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "r"))
    assert missing.returncode == 2 and "nope.h5: cannot read as HDF5" in missing.stderr
    assert "Traceback" not in missing.stderr


def test_the_mirror_image_of_a_lever_up_is_the_lever_up_of_the_mirror_image():
    rng = np.random.default_rng([7, 1])
    corners = random_polygon(rng, n_corners=6)
    points, edges = force_points(rng, corners)
    world = LeverUpWorld()
    try:
        world.set_shape(corners, centroid(corners))
        labels = np.stack([world.lever_up(pt) for pt in points[::3]])
        image = mirrored(Shape(corners, points[::3], edges[::3], labels))
        world.set_shape(image.corners, centroid(image.corners))
        simulated = np.stack([world.lever_up(pt) for pt in image.force_points])
    finally:
        world.close()
    assert np.array_equal(simulated, image.labels)  # the simulator is mirror symmetric here
    x, y = image.corners[:, 0], image.corners[:, 1]
    assert (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() > 0  # still counter-clockwise
    a, b = image.corners[image.force_edges], image.corners[(image.force_edges + 1) % len(corners)]
    cross = (b - a)[:, 0] * (image.force_points - a)[:, 1] - (b - a)[:, 1] * (image.force_points - a)[:, 0]
    assert np.allclose(cross, 0, atol=1e-12)  # each force point lies on the edge the image names
    twice = mirrored(image)
    assert np.array_equal(twice.corners, corners) and np.array_equal(twice.labels, labels)


def test_mirrored_scoring_predicts_a_shape_and_its_mirror_image_alike_and_off_is_the_plain_learner(tmp_path):
    path, _ = record_lever_up(tmp_path / "lu.h5", n_shapes=6, seed=2)
    shapes = load_lever_up(path)
    train, test = shapes[:4], shapes[4:]
    for name in ("MLP", "SVM"):
        model = classifiers(0)[name]
        both = Supports(name, model, True, 0, mirror=True).fit(train)
        direct = both.predict(test, "corner")
        assert set(direct.tolist()) == {0, 1}  # not a constant, which any reversal would leave alike
        image = both.predict([mirrored(s) for s in test], "corner")
        sizes = np.cumsum([len(s.corners) for s in test for _ in s.force_points])[:-1]
        assert np.array_equal(direct, np.concatenate([c[::-1] for c in np.split(image, sizes)]))
        plain = Supports(name, classifiers(0)[name], True, 0, mirror=False).fit(train)
        x_te, _, _ = features(test, True)
        assert np.array_equal(plain.predict(test, "corner"), plain.model.predict(x_te))
        if name == "MLP":  # the solver saw t_ = epochs x rows: the mirror images double the rows
            rows = len(features(train, True)[1])
            assert both.model[-1].t_ == 2 * rows * both.model[-1].n_iter_
            assert plain.model[-1].t_ == rows * plain.model[-1].n_iter_


def test_edge_decoding_gives_each_case_the_two_corners_of_the_edge_whose_scores_sum_highest(tmp_path):
    path, _ = record_lever_up(tmp_path / "lu.h5", n_shapes=6, seed=2)
    shapes = load_lever_up(path)
    supports = Supports("MLP", classifiers(0, {"max_iter": 30})["MLP"], True, 0).fit(shapes[:4])
    assert supports.decode == "edge"  # the default (DECODE)
    test = shapes[4:]
    score, edges = supports.score(test), supports.predict(test)
    starts = np.cumsum([len(s.corners) for s in test for _ in s.force_points])[:-1]
    per_corner = supports.predict(test, "corner")
    assert np.array_equal(per_corner, (score > 0).astype(int))
    for case, chosen in zip(np.split(score, starts), np.split(edges, starts), strict=True):
        pairs = case + np.roll(case, -1)  # pair i: corners i and i + 1
        first = int(np.flatnonzero(chosen)[0])
        edge = len(case) - 1 if chosen[0] and chosen[-1] else first
        assert chosen.sum() == 2 and chosen[(edge + 1) % len(case)] and pairs[edge] == pairs.max()
    assert not np.array_equal(per_corner, edges)  # the two decisions differ somewhere
    with pytest.raises(CnmpError, match="decode 'pairs'"):
        Supports("MLP", classifiers(0)["MLP"], True, 0, decode="pairs")


def test_a_recording_of_another_lift_is_told_apart_from_one_of_the_lift_in_use(tmp_path):
    path, _ = record_lever_up(tmp_path / "lu.h5", n_shapes=1, seed=4)
    assert records_this_lift(path)
    with h5py.File(path, "a") as f:  # a file of before: no ramp_s, read at 0.1 rad
        settings = json.loads(f.attrs["settings"])
        del settings["ramp_s"]
        f.attrs["settings"] = json.dumps(settings | {"tilt_rad": 0.1})
    assert not records_this_lift(path)
