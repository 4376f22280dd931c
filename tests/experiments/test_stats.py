"""Figures across training seeds: Wilson and Student-t intervals, verdicts counted over seeds."""

from __future__ import annotations

import pytest

from cnmp_cli.experiments.stats import Count, Mean, combine, combine_rows, t_interval, to_json, wilson


def test_the_wilson_interval_matches_its_textbook_values():
    assert wilson(18, 20) == pytest.approx((0.6990, 0.9721), abs=1e-4)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson(10, 10)[1] == pytest.approx(1.0) and wilson(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert wilson(50, 100)[1] - wilson(50, 100)[0] < wilson(5, 10)[1] - wilson(5, 10)[0]  # narrows with n


def test_the_student_t_interval_over_seeds():
    mean, half = t_interval([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.3027 / 3**0.5, rel=1e-4)  # t(0.975, 2) sd / sqrt(n)
    assert t_interval([0.7]) == (0.7, None)


def test_cells_across_seeds_average_rates_and_values_and_count_verdicts():
    seeds = [
        to_json((Count(9, 10), Mean(1.0, 2, "°"), "avoids")),
        to_json((Count(7, 10), Mean(3.0, 2, "°"), "avoids")),
    ]
    text = combine(seeds)
    _, half = t_interval([90.0, 70.0])  # the same test episodes in each seed: rates averaged, not pooled
    assert text == f"80 ± {half:.0f} % (9/10, 7/10) / 2.00° ± {12.7062:.2f} / avoids"
    lo, hi = wilson(9, 10)
    assert combine(seeds[:1]) == f"9/10 ({100 * lo:.0f}–{100 * hi:.0f} %) / 1.00° / avoids"  # one seed
    lo, hi = wilson(5, 8)  # a baseline that the training seed does not change
    assert combine([to_json(Count(5, 8))] * 3) == f"5/8 ({100 * lo:.0f}–{100 * hi:.0f} %) in every seed"
    assert combine([to_json(Mean(0.25))] * 3) == "0.250"
    # a baseline's solve that differs in its last digits from one process to the next is one figure
    assert combine([to_json(Mean(v)) for v in (0.25, 0.25 * (1 + 1e-9), 0.25)]) == "0.250"
    assert combine([to_json(Mean(v)) for v in (0.25, 0.2501, 0.25)]).startswith("0.250 ± ")
    assert combine([to_json(Mean(v)) for v in (0.0, 1e-17, 0.0)]) == "0.000"  # zero: an absolute floor
    verdicts = combine([to_json("avoids"), to_json("collides"), to_json("avoids")])
    assert verdicts == "avoids in 2 of 3 seeds, collides in 1 of 3 seeds"
    rows = combine_rows(
        [3, 4],
        [[{"metric": "m", "thesis": "t", "cells": {"cnmp": s}}] for s in seeds],
    )
    assert rows[0]["cnmp"] == text and rows[0]["per_seed"]["cnmp"]["4"] == seeds[1]
