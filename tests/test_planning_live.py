"""``python -m planning evaluate --views live``: the loop closed through the simulator, on a CPU.

Tiny assets as in ``test_planning_evaluate``; the sonar is cheapened (32 px, one ray per pixel)
so that a survey of three targets renders in about a second.
"""

from __future__ import annotations

import dataclasses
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
    # EXH flies every leg of every target, so the whole rings were rendered, all in the first step's launch.
    assert live["views_rendered"] == 3 * 6 and live["render_launches"] == 1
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


BATCH_ROWS = ("single-pass", "imvp", "gmvatr-avg+vqf", "gmvatr+rand2", "sv-or+rand", "gmvatr+vqf")
"""Rows of the batching tests: every decision kind (V-QF on two classifiers, IMVP, RAND2 through
V-QF's counts, RAND1, the single pass's survey crop), no EXH, so views are rendered on demand."""
VOLATILE_LIVE_KEYS = ("render_launches", "render_s", "encode_s", "survey_crops_s", "decision_s", "stage_s", "batching")
"""What a live run records about how it rendered (not what): the only keys the two paths may differ in."""


def _run_live(assets, out, *, batch_scenes, methods=BATCH_ROWS, seeds=(0, 1), surveys=3, sr=True):
    """A small live evaluation through the library; returns (run, its files' bytes, its JSON record)."""
    from planning import SurveyConfig
    from planning.evaluation.experiment import LiveOptions, TablesConfig, run_tables, write_outputs

    survey = dataclasses.replace(SurveyConfig.paper(), target_count=3)
    config = TablesConfig(survey=survey, seeds=seeds, surveys=surveys, views="live", method_keys=methods,
                          strategies=("asr", "sr") if sr else ("asr",), assets_dir=assets, progress=False,
                          live=LiveOptions(image_size=32, rays_per_bin=1, along_track_rays=1,
                                           batch_scenes=batch_scenes, encode_batch=32))
    run = run_tables(config)
    written = write_outputs(run, out, argv=["test"], plots=False)
    files = {path.name: path.read_bytes() for path in written if path.suffix in (".md", ".csv")
             and path.name != "REPRODUCTION.md"}
    return run, files, json.loads((out / "evaluation_live.json").read_text())


def _stable(record: dict) -> dict:
    """The record without the wall time, the date and the render statistics of VOLATILE_LIVE_KEYS."""
    record = json.loads(json.dumps(record))
    for key in ("wall_time_s", "date", "date_utc", "started_utc"):
        record.pop(key, None)
    for key in VOLATILE_LIVE_KEYS:
        record["assets"]["live"].pop(key)
    return record


def test_batched_live_tables_match_the_unbatched_run(tiny_assets, tmp_path):
    """2 seeds x 3 surveys x 6 rows, SR and ASR: with the views due at each decision step of all
    surveys and rows rendered in one launch, the tables (md, csv) are byte-identical and the
    evaluation JSON equal, up to the render statistics, to the run that renders each view when a
    policy first asks for it, one survey at a time; the same views are rendered, in far fewer launches."""
    _, batched_files, batched = _run_live(tiny_assets, tmp_path / "batched", batch_scenes=1024)
    _, unbatched_files, unbatched = _run_live(tiny_assets, tmp_path / "unbatched", batch_scenes=None)
    assert sorted(batched_files) == ["table1_live.csv", "table1_live.md", "table1_sr_live.csv", "table1_sr_live.md",
                                     "table2_live.csv", "table2_live.md", "table2_sr_live.csv", "table2_sr_live.md"]
    assert batched_files == unbatched_files
    assert _stable(batched) == _stable(unbatched)
    live, reference = batched["assets"]["live"], unbatched["assets"]["live"]
    assert live["views_rendered"] == reference["views_rendered"] > 6 * 3
    # the same predictions were computed (counts compared by _stable), and their times kept
    assert live["decisions"]["class_probs"] > 0 and set(live["decision_s"]) == set(live["decisions"])
    steps = live["batching"]["decision_steps"]
    assert live["render_launches"] == steps <= 7 < reference["render_launches"]
    # V-QF: one padded forward per decision when flown one survey at a time, a few for all of them batched
    assert reference["batching"]["vqf_forwards"] == reference["decisions"]["vqf"] > 0
    assert live["batching"]["vqf_forwards"] * 3 < reference["batching"]["vqf_forwards"]
    # the host stages, each less the view and decision timers inside it, fit in the wall time
    for record in (batched, unbatched):
        info = record["assets"]["live"]
        stages = info["stage_s"]
        assert set(stages) >= {"load", "targets", "geometry", "flights", "classify_and_metrics"}
        assert min(stages.values()) >= 0.0
        timed = (sum(stages.values()) + sum(info["decision_s"].values()) + info["render_s"] + info["encode_s"]
                 + info["survey_crops_s"])
        assert timed <= record["wall_time_s"] + 0.01
    assert "chain_walk" in live["stage_s"] and "chain_walk" not in reference["stage_s"]


def test_batched_live_renders_one_launch_per_decision_step(tiny_assets, tmp_path, monkeypatch):
    """Render launches are counted at the renderer: one per decision step of the whole group (not
    one per survey or target), each holding views of several surveys; with the group capped at one
    survey (batch_scenes = N) there is one group, and so one set of steps, per survey."""
    from sonarsim import SideScanRenderer

    calls = []
    render = SideScanRenderer.render

    def counting(self, scenes, **kwargs):
        calls.append(len(scenes))
        return render(self, scenes, **kwargs)

    monkeypatch.setattr(SideScanRenderer, "render", counting)
    run, _, record = _run_live(tiny_assets, tmp_path / "group", batch_scenes=1024, sr=False)
    live = record["assets"]["live"]
    assert len(calls) == live["render_launches"] == live["batching"]["decision_steps"] >= 2
    assert all(count == 6 * 3 for count in calls)  # every launch over the scenes of all six surveys
    calls.clear()
    _, _, record = _run_live(tiny_assets, tmp_path / "single", batch_scenes=3, sr=False)
    live = record["assets"]["live"]
    assert len(calls) == live["render_launches"] == live["batching"]["decision_steps"] >= 6
    assert all(count == 3 for count in calls)


def test_live_features_do_not_depend_on_what_was_rendered_beside_them(tiny_assets):
    """A view's features are the same bits whether it was rendered and encoded alone (one survey,
    on demand) or in one step beside the views of other targets and surveys: encoder batches are
    padded to one size, and each view's pixels depend only on its scene, heading and seeds."""
    from planning import SurveyConfig
    from planning.evaluation.assets import load_assets
    from planning.evaluation.live import LiveBank, LiveOptions, ViewsPending

    assets = load_assets(tiny_assets, classifier_kinds=["gmvatr-avg", "sv"])
    options = LiveOptions(image_size=32, rays_per_bin=1, along_track_rays=1, encode_batch=32)
    alone = LiveBank(assets, SurveyConfig.paper(), options)
    targets = alone.draw_targets(np.random.default_rng(5), 3)
    reference, _ = alone.ring_features("gmvatr-avg", targets.keys[1], (4,))
    assert alone.launches == 1 and alone.views_rendered == 1
    together = LiveBank(assets, SurveyConfig.paper(), options)
    other = together.draw_targets(np.random.default_rng(9), 3)
    mine = together.draw_targets(np.random.default_rng(5), 3)
    together.begin_group([other, mine])
    together.collecting = True
    rings = [(key, range(6)) for key in other.keys] + [(mine.keys[1], (0, 4)), (mine.keys[2], (5,))]
    for key, ring in rings:
        with pytest.raises(ViewsPending):
            together.ensure_views(key, ring)
    together.collecting = False
    assert together.render_due() == 3 * 6 + 2 + 1
    together.end_group()
    assert together.launches == 1
    features, _ = together.ring_features("gmvatr-avg", mine.keys[1], (4,))
    assert together.launches == 1  # nothing rendered again
    np.testing.assert_array_equal(features, reference)
    np.testing.assert_array_equal(together.sv_view_probs(mine.keys[1], (4,)), alone.sv_view_probs(targets.keys[1], (4,)))
