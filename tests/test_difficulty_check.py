"""The bound of benchmarks/difficulty_check.py on a single view's accuracy, against explicit populations."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "difficulty_check.py"
_spec = importlib.util.spec_from_file_location("difficulty_check", _PATH)
difficulty_check = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(difficulty_check)


def _population(rng, count):
    """Random episodes: views taken (1..3), first view right?, final prediction right?"""
    views = rng.choice([1, 2, 3], size=count, p=[0.85, 0.1, 0.05])
    first_right = rng.random(count) < 0.8
    # One view: the final prediction is the first view's; more views may fix or break it.
    final_right = np.where(views == 1, first_right, rng.random(count) < 0.9)
    return views, first_right, final_right


def test_bound_holds_for_random_populations():
    rng = np.random.default_rng(0)
    for _ in range(200):
        views, first_right, final_right = _population(rng, 50)
        average = views.mean()
        if average > 2:
            continue
        over_all, over_stopped = difficulty_check.first_view_bound(final_right.mean(), average)
        assert first_right.mean() >= over_all - 1e-12
        assert first_right[views == 1].mean() >= over_stopped - 1e-12


def test_bound_is_tight():
    # 8 targets stop after one view, all right; 2 take two views, first wrong, final right.
    views = np.array([1] * 8 + [2] * 2)
    first_right = np.array([True] * 8 + [False] * 2)
    over_all, over_stopped = difficulty_check.first_view_bound(1.0, views.mean())
    assert over_all == pytest.approx(first_right.mean())
    assert over_stopped == pytest.approx(1.0)


def test_one_view_everywhere_is_the_accuracy_itself():
    assert difficulty_check.first_view_bound(0.7, 1.0) == pytest.approx((0.7, 0.7))
    with pytest.raises(ValueError):
        difficulty_check.first_view_bound(0.9, 2.5)
