"""The experiments' metrics, each pinned on a hand-made case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cnmp_cli.experiments.metrics import (
    avoids_obstacle,
    distance_to_nearest_demo,
    joint_errors_deg,
)
from cnmp_cli.tasks.synthetic import Obstacle2D

T = np.linspace(0.0, 1.0, 301)  # holds t = 0.5, where the obstacle is widest


def test_a_path_through_the_obstacle_collides_and_one_around_it_does_not():
    straight = np.stack([T, np.zeros_like(T)], 1)
    assert not avoids_obstacle(straight)
    around = np.stack([T, 0.45 * np.exp(-(((T - 0.5) / 0.3) ** 2))], 1)
    assert avoids_obstacle(around)
    grazing = np.stack([T, np.full_like(T, Obstacle2D.RADIUS)], 1)  # touches the top of the circle
    assert not avoids_obstacle(grazing)


def test_distance_to_the_nearest_demo_is_that_of_the_closest_one():
    a, b = np.zeros((50, 2)), np.ones((50, 2))
    path = a + np.array([0.3, 0.4])  # 0.5 from a everywhere, farther from b
    assert distance_to_nearest_demo(path, [b, a]) == pytest.approx(0.5)


def test_joint_error_of_a_known_offset_in_degrees():
    truth = np.random.default_rng(0).normal(size=(100, 6))
    offset = np.zeros(6)
    offset[2] = math.radians(1.5)
    offset[4] = -math.radians(0.25)
    errors = joint_errors_deg(truth + offset, truth)
    np.testing.assert_allclose(errors, [0, 0, 1.5, 0, 0.25, 0], atol=1e-9)


def test_the_switching_rule_accepts_a_switch_and_rejects_staying_constant_or_averaging():
    from cnmp_cli.experiments.metrics import switches_primitives

    t = np.linspace(0.0, 1.0, 201)
    up, down = np.tanh(4 * (2 * t - 1)), -np.tanh(4 * (2 * t - 1))  # the §7.6 demos
    conditions = [(0.0, 1.0), (1.0, 1.0)]
    w = 1 / (1 + np.exp(-(t - 0.5) / 0.03))  # from "down" to "up" around t = 0.5
    switch = switches_primitives((1 - w) * down + w * up, t, [up, down], conditions)
    assert switch["switches"] and switch["start_primitive"] == 1 and switch["end_primitive"] == 0
    constant = switches_primitives(np.ones_like(t), t, [up, down], conditions)
    assert constant["meets_conditions"] and not constant["switches"]  # meets both, follows neither
    average = switches_primitives(0.5 * (up + down), t, [up, down], conditions)
    assert not average["meets_conditions"] and not average["switches"]
    one = switches_primitives(down, t, [up, down], conditions)
    assert not one["switches"]  # follows one primitive throughout: misses (t=1, y=1)
