"""A planned tour over some of its stops: exact Cartesian length, the arm's time calibrated on the plan."""

from __future__ import annotations

import numpy as np
import pytest

from viewplan.ordering.subset import subset_cycle_time_s, subset_tour_length_mm


def test_the_length_over_all_stops_is_the_tour_and_dropping_stops_follows_the_order():
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    order = np.array([0, 1, 2, 3])
    assert subset_tour_length_mm(d, order, np.ones(4, bool), closed=True) == pytest.approx(4.0)
    assert subset_tour_length_mm(d, order, np.array([1, 0, 1, 0], bool), closed=True) == pytest.approx(2 * np.sqrt(2))
    assert subset_tour_length_mm(d, order, np.array([1, 1, 0, 0], bool), closed=False) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="keep"):
        subset_tour_length_mm(d, order, np.ones(3, bool), closed=True)


def test_the_cycle_time_over_all_stops_is_the_plans_and_never_grows_when_stops_are_dropped():
    rng = np.random.default_rng(0)
    q = rng.uniform(-2, 2, (12, 6))
    v, a = np.full(6, 3.0), np.full(6, 6.0)
    keep = np.ones(12, bool)
    full = subset_cycle_time_s(q, keep, v, a, motion_time_s=20.0, dwell_per_stop_s=0.5, closed=True)
    assert full == pytest.approx(20.0 + 6.0)
    keep[::2] = False
    half = subset_cycle_time_s(q, keep, v, a, motion_time_s=20.0, dwell_per_stop_s=0.5, closed=True)
    assert half < full  # fewer stops: less dwell, and direct moves obey the triangle inequality
