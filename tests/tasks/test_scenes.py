"""Scenes are stored with what was drawn in them, never replayed."""

from __future__ import annotations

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
    from cnmp_cli.tasks.robot import Visual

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
