"""Scenes are stored with what was drawn in them, never replayed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cnmp_cli.experiments.metrics import (
    avoids_walls,
)
from cnmp_cli.record import record
from cnmp_cli.tasks import geometry

T = np.linspace(0.0, 1.0, 301)  # holds t = 0.5


def test_a_recorded_room_is_stored_with_its_demo_and_a_path_through_a_wall_collides(tmp_path):
    demos = record("rooms", tmp_path / "rooms.h5", n_demos=3, n_valid=2, seed=7).path
    from cnmp_cli import load_demos

    for d in load_demos(demos).demos:
        room = d.scene["room"]
        np.testing.assert_array_equal(geometry.room_mask(room, 32), d.obs["image"][0])
        assert avoids_walls(np.hstack([d.obs["x"], d.obs["y"]]), room)
        assert not avoids_walls(np.stack([T, np.full_like(T, 0.02)], 1), room)  # along the floor wall


@pytest.mark.parametrize("seed", [1000, 1003])
def test_a_drawn_visual_scene_builds_its_target_and_a_given_scene_is_kept(seed):
    from cnmp_cli.tasks.visual import Visual

    task = Visual()
    try:
        drawn = task.episode_scene(np.random.default_rng(seed), None, {})
        task.env.reset(drawn)
        np.testing.assert_allclose(Visual.path(drawn)[-1], task.env.layout.target)
        again = task.episode_scene(np.random.default_rng(seed + 7), None, dict(drawn))  # a whole scene given
        assert again == drawn
        other = task.episode_scene(np.random.default_rng(seed + 1), None, {})
        assert other["room"] != drawn["room"]
    finally:
        task.close()


def test_test_demos_draw_settings_and_rooms_of_their_own():
    from cnmp_cli.tasks import get_task

    pick = get_task("ur10-pick-place")
    grid = {tuple(s) for s in pick.arg("settings")} | {tuple(s) for s in pick.arg("valid_settings")}
    drawn = [pick.draw_scene(i, "test", np.random.default_rng([0, i]), 8, 0) for i in range(9, 29)]
    settings = {(s["h_o"], s["h_w"]) for s in drawn}
    assert len(settings) == 20 and not settings & grid  # drawn, not the demonstrated grid
    assert all(2 <= o <= 6 and 2 <= w <= 8 for o, w in settings)  # inside the training range
    visual = get_task("ur10-visual", paths_per_scene=3)
    rooms = {
        split: [
            json.dumps(visual.draw_scene(i, split, np.random.default_rng([0, i]), 6, 0)["room"])
            for i in range(6)
        ]
        for split in ("train", "valid", "test")
    }
    assert rooms["test"][0] == rooms["test"][2] != rooms["test"][3]  # three paths per room
    assert not set(rooms["test"]) & (set(rooms["train"]) | set(rooms["valid"]))


def test_visual_wall_gap_sets_the_least_gap_of_the_demos_rooms():
    from cnmp_cli.tasks import geometry, get_task

    def gaps(task) -> np.ndarray:
        rooms = [
            task.draw_scene(i, "train", np.random.default_rng([1, i]), 200, 0)["room"] for i in range(200)
        ]
        return np.array([geometry.room_gap(r) for r in rooms])

    default, narrow = gaps(get_task("ur10-visual")), gaps(get_task("ur10-visual", wall_gap=0.12))
    assert default.min() >= geometry.WALL_GAP - 1e-9 and narrow.min() >= 0.12 - 1e-9
    assert (narrow < geometry.WALL_GAP).mean() > 0.1  # the narrower rooms are drawn, not only allowed


def test_given_test_settings_are_cycled_after_the_training_and_validation_demos():
    from cnmp_cli.errors import CnmpError
    from cnmp_cli.tasks import get_task

    pick = get_task("ur10-pick-place", test_settings=[[3, 3], [4, 7]])
    rng = np.random.default_rng(0)
    drawn = [pick.draw_scene(i, "test", rng, 8, 0, 1) for i in range(9, 12)]
    assert [(s["h_o"], s["h_w"]) for s in drawn] == [(3, 3), (4, 7), (3, 3)]
    assert (
        pick.draw_scene(0, "train", rng, 8, 0, 1)["h_o"],
        pick.draw_scene(8, "valid", rng, 8, 0, 1)["h_w"],
    ) == (
        2,
        5,
    )
    with pytest.raises(CnmpError, match=r"test_settings=\[\[3, 3, 1\]\].*\[number, number\]"):
        get_task("ur10-pick-place", test_settings=[[3, 3, 1]])


def test_the_expert_solves_a_drawn_moved_scene_and_touches_in_one_that_crowds_its_target():
    """§7.3 keeps a case only where the expert solves the moved scene: case 0's drawn move leaves a way
    through (it places cleanly); the same wall moved beside the target (centre at 0.88 of the path, where
    no training room has one) makes it touch."""
    from cnmp_cli.experiments.visual import draw_case, fair_moved_room, moved_room
    from cnmp_cli.tasks.visual import Visual

    task = Visual()
    try:
        scene, (_, shift) = draw_case(0, 0)
        crowding = (0.88 - scene["room"][0]) * (Visual.REGION_Y[1] - Visual.REGION_Y[0])
        assert not fair_moved_room(moved_room(scene["room"], crowding))
        achieved = [
            task.run_expert(dict(scene, room=moved_room(scene["room"], move)))[0]
            for move in (0.0, shift, crowding)
        ]
        assert achieved == [True, True, False]
    finally:
        task.close()


def test_room_and_table_coordinates_round_trip():
    from cnmp_cli.tasks.visual import Visual

    uv = np.random.default_rng(0).uniform(0.0, 1.0, (20, 2))
    np.testing.assert_allclose(Visual.to_room(Visual.to_table(uv)), uv, atol=1e-12)
