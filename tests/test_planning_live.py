"""``python -m planning evaluate --views live``: the loop closed through the simulator, on a CPU.

Tiny assets as in ``test_planning_evaluate``; the sonar is cheapened (32 px, one ray per pixel)
so that a survey of three targets renders in about a second.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_planning_evaluate import METHOD_NAMES, _table_rows, make_tiny_assets

from planning.evaluation.tables import TABLE_ORDER

CHEAP_SONAR = ["--live-image-size", "32", "--live-rays-per-bin", "1", "--live-along-track-rays", "1"]


@pytest.fixture(scope="module")
def tiny_assets(tmp_path_factory):
    """Tiny assets over a toy store of 100 targets."""
    base = tmp_path_factory.mktemp("live-assets")
    store = make_toy_store(base / "toy.zarr", target_count=100)
    return make_tiny_assets(base / "assets", store)


def test_live_survey_produces_tables(tiny_assets, tmp_path):
    """One live survey of three new targets renders every view it flies and writes table1_live.md and
    table2_live.md with every row, beside the replayed tables, and REPRODUCTION.md compares them."""
    from planning.cli import main

    out = tmp_path / "out"
    common = ["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "1", "--target-count", "3",
              "--out", str(out), "--no-progress", "--no-plots"]
    assert main(common) == 0
    assert main([*common, "--views", "live", *CHEAP_SONAR]) == 0
    for table in (1, 2):
        rows = _table_rows(out / f"table{table}_live.md")
        assert list(rows) == [METHOD_NAMES[key] for key in TABLE_ORDER[table]]
        assert (out / f"table{table}.md").is_file()
    record = json.loads((out / "evaluation_live.json").read_text())
    assert record["views"] == "live" and record["target_count"] == 3
    live = record["assets"]["live"]
    assert live["sonar"]["image_size"] == 32 and live["sonar"]["rays_per_bin"] == 1
    # EXH flies every leg of every target, so the whole rings were rendered, one launch per target.
    assert live["views_rendered"] == 3 * 6 and live["render_launches"] == 3
    assert any("LIVE_STREAM" in note for note in record["notes"])
    for metrics in record["metrics"]["asr"].values():
        assert 0.0 <= metrics["accuracy"]["mean"] <= 1.0
        assert 1.0 <= metrics["views_over_targets"]["mean"] <= 6.0
    reproduction = (out / "REPRODUCTION.md").read_text()
    assert "Closed loop: live views beside replayed ones" in reproduction


def test_live_views_are_on_demand_and_reproducible(tiny_assets):
    """Without an EXH row only the requested views are rendered, and the same survey seed renders
    the same targets and pixels again."""
    from planning import SurveyConfig
    from planning.evaluation.assets import load_assets
    from planning.evaluation.experiment import LiveOptions
    from planning.evaluation.live import LiveBank

    assets = load_assets(tiny_assets, classifier_kinds=["gmvatr-avg", "sv"])
    options = LiveOptions(image_size=32, rays_per_bin=1, along_track_rays=1)
    features = []
    for _ in range(2):
        bank = LiveBank(assets, SurveyConfig.paper(), options, prefetch_ring=False)
        targets = bank.draw_targets(np.random.default_rng(11), 2)
        first, _ = bank.ring_features("gmvatr-avg", targets.keys[0], (2, 3))
        assert bank.views_rendered == 2
        bank.sv_view_probs(targets.keys[0], (3,))  # already rendered: nothing new
        assert bank.views_rendered == 2
        features.append((targets.classes.tolist(), first))
    assert features[0][0] == features[1][0]
    np.testing.assert_array_equal(features[0][1], features[1][1])
