"""benchmarks/staging.py stages what the writer stages: both of its copy plans put every target's
views, bit for bit, into its unit's buffer, with the copy counts its table reports."""

import importlib.util
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sonarsim.dataset.layout import StoreLayout

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "staging.py"
_spec = importlib.util.spec_from_file_location("staging", _PATH)
staging = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(staging)


@pytest.mark.parametrize("strategy, copies", [("per-target", 12), ("per-run", 3)])
def test_both_stagings_fill_every_unit_exactly(strategy, copies):
    layout = StoreLayout(4)
    batch = list(range(12))
    assert len(staging.copy_spans(strategy, batch, layout)) == copies
    rng = np.random.default_rng(3)
    image = rng.random((12, 2, 5, 5), dtype=np.float32)
    labels = rng.integers(0, 3, size=(12, 2, 5, 5), dtype=np.uint8)
    units = {u: (np.full((4, 2, 5, 5), np.nan, np.float32), np.full((4, 2, 5, 5), 255, np.uint8)) for u in range(3)}
    args = SimpleNamespace(batches=1, batch_targets=12)
    assert staging.stage(strategy, args, layout, image, labels, units) >= 0.0
    for u in range(3):
        np.testing.assert_array_equal(units[u][0], image[4 * u : 4 * u + 4])
        np.testing.assert_array_equal(units[u][1], labels[4 * u : 4 * u + 4])


def test_bad_arguments_exit_with_a_message(capsys):
    with pytest.raises(SystemExit) as exc:
        staging.parse_args(["--batch-targets", "0"])
    assert exc.value.code == 2
    assert "--batch-targets must be at least 1" in capsys.readouterr().err


@pytest.mark.parametrize("threads", [0, 2])
def test_write_pool_rate_counts_the_units_its_writers_finished(tmp_path, monkeypatch, threads):
    # The busy writers' rate is the views of the units they finished during the staging's timings,
    # over those timings' seconds: never more units than write_unit calls returned, none at all
    # without writers. A stand-in write_unit (1 ms, GIL released) lets many units finish meanwhile.
    finished = []

    def stand_in_write_unit(*args, **kwargs):
        time.sleep(0.001)
        finished.append(1)

    monkeypatch.setattr(staging, "write_unit", stand_in_write_unit)
    layout = StoreLayout(4)
    rng = np.random.default_rng(5)
    image = rng.random((8, 2, 5, 5), dtype=np.float32)
    labels = rng.integers(0, 3, size=(8, 2, 5, 5), dtype=np.uint8)
    units = {u: (np.empty((4, 2, 5, 5), np.float32), np.empty((4, 2, 5, 5), np.uint8)) for u in range(2)}
    args = SimpleNamespace(batches=2000, batch_targets=8, views=2, repeats=3)
    times, pool = staging.timed(threads, args, layout, image, labels, units, (image[:4], labels[:4]), tmp_path)
    assert set(times) == set(staging.STRATEGIES) and all(len(t) == 3 for t in times.values())
    assert pool["write_threads"] == threads and pool["seconds"] > 0
    assert pool["units_written"] <= len(finished)
    if threads == 0:
        assert pool["units_written"] == 0 and pool["write_views_per_s"] is None
    else:
        assert pool["units_written"] >= 1
        unit_views = layout.unit_targets * args.views
        assert pool["write_views_per_s"] == pytest.approx(pool["units_written"] * unit_views / pool["seconds"], rel=1e-3)
