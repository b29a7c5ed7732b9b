"""The store statistics' arithmetic (benchmarks/physics_stats.py) on synthetic views."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "physics_stats.py"
_spec = importlib.util.spec_from_file_location("physics_stats", _PATH)
physics_stats = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(physics_stats)


def synthetic_view():
    """Seabed 1, a 10 x 20 shadow whose core reads 0.01 and whose edge 0.5, a highlight of 100 and
    one glint pixel of 1e4; a noise floor of 0.01 everywhere."""
    image = np.ones((40, 40))
    labels = np.zeros((40, 40), dtype=np.uint8)
    labels[10:20, 10:30] = 2
    image[10:20, 10:30] = 0.5
    image[11:19, 11:29] = 0.01
    labels[10:20, 5:10] = 1
    image[10:20, 5:10] = 100.0
    image[10, 5] = 1e4
    return image, labels, np.full(40, 0.01)


def test_view_statistics_known_answers():
    """Median-pixel SNR ignores the glint (40 dB), the mean feels it; the contrast is the core's (20 dB)."""
    image, labels, floor = synthetic_view()
    snr_median, snr_mean, contrast = physics_stats.view_statistics(image, labels, floor)
    assert snr_median == pytest.approx(40.0)
    assert snr_mean == pytest.approx(10 * np.log10((49 * 100 + 1e4) / 50 / 0.01))
    assert contrast == pytest.approx(20.0)


def test_quantiles_spread():
    """The 5-95 % spread of 0..100 is 90; NaNs are left out."""
    q = physics_stats.quantiles(np.concatenate([np.linspace(0, 100, 1001), [np.nan]]))
    assert q["count"] == 1001 and q["spread_5_95"] == pytest.approx(90.0)


def test_spread_decomposition_separates_targets_from_views():
    """SNR = a_t + b_k: the between-target spread is a's, the within-target spread b's; a row with a NaN is left out."""
    a = np.linspace(0, 100, 1001)
    b = np.array([-3.0, -1.0, 0.0, 0.0, 1.0, 3.0])  # zero mean, so each target's mean is a_t
    table = a[:, None] + b[None, :]
    table = np.vstack([table, [np.nan, 0, 0, 0, 0, 0]])
    d = physics_stats.spread_decomposition(table)
    assert d["targets"] == 1001
    assert d["between_target_spread_5_95"] == pytest.approx(90.0)
    assert d["within_target_spread_5_95"] == pytest.approx(6.0)
