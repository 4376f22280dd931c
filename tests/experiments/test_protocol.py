"""The experiments' protocol: conditions and test draws that measure what their labels say."""

from __future__ import annotations

import numpy as np

from cnmp_cli import load_demos
from cnmp_cli.experiments.obstacle2d import random_conditions
from cnmp_cli.tasks.synthetic import Obstacle2D


def test_obstacle2d_random_conditions_are_uniform_between_the_demos_and_outside_the_obstacle(obstacle_file):
    demos = load_demos(obstacle_file)
    t = np.linspace(0.0, 1.0, 300)
    paths = [
        np.stack([np.interp(t, d.phase(), d.sm(demos.sm_channels)[:, k]) for k in range(2)], 1)
        for d in demos.split("train")
    ]
    conditions, drawn = random_conditions(paths, t, 400, seed=0)
    assert len(conditions) == 400 and drawn > 400  # some draws fell inside the obstacle and were redrawn
    stacked = np.stack(paths)
    times = np.array([tc for tc, _ in conditions])
    assert times.min() < 0.05 and times.max() > 0.95 and abs(np.median(times) - 0.5) < 0.1
    for tc, (x, y) in conditions:
        low, high = np.interp(tc, t, stacked[:, :, 1].min(0)), np.interp(tc, t, stacked[:, :, 1].max(0))
        assert low <= y <= high
        assert Obstacle2D.clearance(np.array([[x, y]])) > 0
    # not points of demos: most conditions lie away from every demo at their t
    gaps = [min(abs(y - np.interp(tc, t, p[:, 1])) for p in paths) for tc, (_, y) in conditions]
    assert np.median(gaps) > 0.03
    assert random_conditions(paths, t, 50, seed=0)[0][0][0] == conditions[0][0]  # seeded


def test_the_obstacle2d_cnmp_avoids_the_obstacle_at_both_figure_7_2_conditions(trained_run):
    from cnmp_cli.experiments.metrics import avoids_obstacle
    from cnmp_cli.predict import Observation, Predictor

    predictor = Predictor.load(trained_run.run_dir)
    t = np.linspace(0.0, 1.0, 300)
    for tc, (x, y) in ((0.2, (0.2, -0.37)), (1.0, (1.0, 0.13))):  # intermediate and end (Figure 7.2)
        mean = predictor.predict([Observation(tc, {"x": np.array([x]), "y": np.array([y])})], t).mean
        assert avoids_obstacle(mean), (tc, x, y)
        assert abs(np.interp(tc, t, mean[:, 1]) - y) < 0.03  # through its condition
