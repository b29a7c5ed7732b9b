"""The survey side of the swath: the lawnmower as a plan, survey-geometry crops, and the Single Pass
LM row classified from them (live and replayed)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_planning_evaluate import make_tiny_assets

from planning.config import SurveyConfig
from planning.lawnmower import plan_lawnmower
from planning.evaluation.survey_plan import lawnmower_plan_json
from planning.evaluation.survey_views import RANGE_BIN_EDGES_M, contact_geometry, crop_across_m, range_bin
from sonarsim.survey.spec import SwathConfig, VehicleMotion, spec_from_dict
from sonarsim.survey.views import SurveyViewRequest, render_survey_view

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_assets(tmp_path_factory):
    base = tmp_path_factory.mktemp("swath-assets")
    return make_tiny_assets(base / "assets", make_toy_store(base / "toy.zarr", target_count=100))


def test_paper_lawnmower_becomes_twelve_survey_lines():
    """The paper's plan: 12 lines of 1.2 km at x = 50 ... 1150 m, alternating south and north, inside the
    region, with the survey's range, height from bottom and speed for the renderer."""
    plan = lawnmower_plan_json(SurveyConfig.paper(), seed=3)
    spec = spec_from_dict(plan)
    assert len(spec.lines) == 12 and len(spec.targets) == 16
    assert [line.start_xy_m[0] for line in spec.lines] == [50.0 + 100.0 * i for i in range(12)]
    assert all(line.length_m == pytest.approx(1200.0) for line in spec.lines)
    headings = [round(math.degrees(line.heading_rad)) for line in spec.lines]
    assert headings == [-90, 90] * 6
    assert plan["survey"] == {"range_m": 50.0, "altitude_m": 10.0, "speed_mps": 2.0}
    assert spec_from_dict(plan).targets == spec.targets  # the seed fixes the targets


@pytest.mark.parametrize("across_m, expected", [
    pytest.param(0.0, 0, id="nadir"), pytest.param(4.99, 0, id="first-bin"), pytest.param(-5.0, 1, id="edge-starboard"),
    pytest.param(47.0, 9, id="far"), pytest.param(50.0, 9, id="swath-edge")])
def test_range_bin_of_an_across_track_distance(across_m, expected):
    """Bins of 5 m from nadir to the 50 m edge, either side."""
    assert range_bin(across_m, RANGE_BIN_EDGES_M) == expected


@pytest.mark.parametrize("across_m, expected", [(49.9, 48.499), (-49.9, -48.499), (48.499, 48.499), (20.0, 20.0),
                                                (-3.0, -3.0), (0.0, 0.0)])
def test_a_live_crop_fits_the_swath(across_m, expected):
    """A contact within half a 3 m patch of the 50 m swath's far edge is rendered at the last whole
    patch, on its own side; any nearer contact where it is."""
    moved = crop_across_m(across_m, 50.0, 3.0)
    assert moved == pytest.approx(expected, abs=1e-9)
    assert abs(moved) + 1.5 < 50.0


def test_contact_geometry_gives_the_line_heading_and_signed_range():
    """A target east of a southbound line is to its port side (positive across-track)."""
    from planning.survey_model import Contact, TargetRecord
    from planning.config import Side

    plan = plan_lawnmower(SurveyConfig.paper())  # line 0: x = 50 m, heading south
    contact = Contact(target_index=0, leg_index=0, along_m=300.0, pose=(50.0, 900.0, -math.pi / 2), side=Side.PORT)
    record = TargetRecord(0, (81.0, 900.0), contact, 0, (), ())
    heading, across = contact_geometry(record, plan)
    assert heading == pytest.approx(-math.pi / 2) and across == pytest.approx(31.0)


@pytest.mark.parametrize("across_m", [pytest.param(12.0, id="port-12m"), pytest.param(-30.0, id="starboard-30m")])
def test_survey_crop_is_centred_on_the_target_with_its_shadow_behind(across_m):
    """A block's crop has its highlight in the middle rows, on the near side of the centre column,
    and its shadow beyond it, on either side of the line; columns span the patch's slant window."""
    from sonarsim import SceneRanges, sample_scene

    scene = sample_scene(np.random.default_rng(1), "block", dims_m=(1.0, 0.8, 0.5), terrain_kind="flat",
                         jitter_materials=False, ranges=SceneRanges(burial_fraction=(0.0, 0.0)))
    config = SwathConfig(motion=VehicleMotion.still(), noise_level=0.0)
    view = render_survey_view(SurveyViewRequest(scene, 0.3, across_m, seed=2), config, device="cpu")
    assert view.image.shape == (120, 120)
    rows, cols = np.nonzero(view.labels == 1)
    assert abs(rows.mean() - 59.5) < 12 and cols.mean() < 62
    shadow_rows, shadow_cols = np.nonzero(view.labels == 2)
    assert shadow_cols.mean() > cols.mean() + 5 and abs(shadow_rows.mean() - 59.5) < 15
    assert view.slant_range_m == pytest.approx(math.hypot(abs(across_m), 10.0))
    assert view.rows_per_ping == pytest.approx(120 / (3.0 / config.ping_spacing_m))


@pytest.mark.parametrize("window_m", [(10.0, 13.0), (-0.4, 1.2), (48.9, 52.0), (-5.0, 60.0)],
                         ids=["inside", "past-the-near-edge", "past-the-far-edge", "past-both-edges"])
def test_crop_from_the_bins_it_reads_equals_the_whole_width_resampled(window_m):
    """``cut_crop`` resamples along-track only the bins its columns read: the crop is bit for bit
    the one that interpolating the whole swath width first gives, also where the slant window runs
    past the swath's first or last bin (the positions clamp there)."""
    from sonarsim.survey.views import _interp_rows, cut_crop

    rng = np.random.default_rng(5)
    pings, bins, bin_size_m, n = 90, 400, 0.125, 120
    side_image = rng.exponential(1.0, (pings, bins)).astype(np.float32)
    side_labels = rng.integers(0, 4, (pings, bins)).astype(np.uint8)
    along_m = np.arange(pings) * 0.1
    crop, labels = cut_crop(side_image, side_labels, along_m, 4.5, window_m, bin_size_m, patch_size_m=3.0, image_size=n)

    rows_m = 4.5 - 1.5 + (np.arange(n) + 0.5) * 3.0 / n  # the whole width, as cut_crop did before
    ping_pos = (rows_m - along_m[0]) / 0.1
    bin_pos = (window_m[0] + (np.arange(n) + 0.5) * (window_m[1] - window_m[0]) / n) / bin_size_m - 0.5
    whole = _interp_rows(_interp_rows(side_image.astype(np.float64), ping_pos).T, bin_pos).T.astype(np.float32)
    assert crop.tobytes() == whole.tobytes()
    ping_idx = np.clip(np.rint(ping_pos).astype(int), 0, pings - 1)
    bin_idx = np.clip(np.rint(bin_pos).astype(int), 0, bins - 1)
    assert labels.tobytes() == side_labels[np.ix_(ping_idx, bin_idx)].tobytes()


def test_single_pass_row_classifies_survey_crops_live_and_replayed(tiny_assets, tmp_path):
    """Live: the Single Pass LM row renders each contact's survey crop. Replayed: with a bank in the
    assets the row reads it (the provenance says which), and the bank's report has every range bin."""
    from planning.evaluation.assets import load_assets
    from planning.cli import main
    from planning.evaluation.survey_views import accuracy_report, bank_path, build_survey_view_bank

    out = tmp_path / "out"
    common = ["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "1", "--target-count", "3",
              "--methods", "single-pass", "--out", str(out), "--no-progress", "--no-plots"]
    assert main([*common, "--views", "live", "--live-image-size", "32"]) == 0
    record = json.loads((out / "evaluation_live.json").read_text())
    assert record["assets"]["single_pass_views"] == "survey-geometry crops rendered live"
    assert main(common) == 0
    assert json.loads((out / "evaluation.json").read_text())["assets"]["single_pass_views"].startswith("closest OID")

    assets = load_assets(tiny_assets, classifier_kinds=["sv"], table_kinds=["sv"])
    bank = build_survey_view_bank(assets, SurveyConfig.paper())
    rows, bins, classes = bank["view_probs"].shape
    assert rows == len(assets.tables["sv"]["target_index"]) and bins == 10 and classes == 5
    np.savez(bank_path(tiny_assets), **bank)
    assert main(common) == 0
    assert json.loads((out / "evaluation.json").read_text())["assets"]["single_pass_views"].startswith("survey-geometry bank")
    report = accuracy_report(bank)
    assert report.count("\n| ") == 11 and "45-50" in report


def test_swath_plan_command_feeds_sonarsim_swath(tmp_path, capsys):
    """``planning swath-plan`` writes a plan that ``sonarsim swath`` reads with the preset's range,
    height from bottom and speed; a bad count is one line and no file."""
    from planning.cli import main as planning_main
    from sonarsim.cli import build_parser
    from sonarsim.cli.swath import survey_from_args

    path = tmp_path / "plan.json"
    assert planning_main(["swath-plan", "--preset", "authors-code", "--target-count", "3", "--out", str(path)]) == 0
    args = build_parser().parse_args(["swath", "--plan", str(path), "--out", str(tmp_path / "s.zarr")])
    spec, config = survey_from_args(args)
    assert len(spec.lines) == 21 and len(spec.targets) == 3
    assert (config.range_m, config.altitude_m, config.speed_mps) == (30.0, 10.0, 2.0)
    capsys.readouterr()
    assert planning_main(["swath-plan", "--target-count", "-1", "--out", str(tmp_path / "bad.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1 and "--target-count" in err
    assert not (tmp_path / "bad.json").exists()


def test_survey_sonar_takes_the_views_physics_version():
    """The Single Pass crops' sonar (``SwathConfig.from_sonar``) renders in the physics version the
    classifier's views were rendered in: 'physical-2' where the views were, 'legacy' for 'legacy'
    and for the withdrawn 'physical' (which has no survey-line version)."""
    from sonarsim.physics.config import SonarConfig
    from sonarsim.survey.spec import SwathConfig

    assert SwathConfig.from_sonar(SonarConfig.physical()).physics_version == "physical-2"
    assert SwathConfig.from_sonar(SonarConfig()).physics_version == "legacy"
    assert SwathConfig.from_sonar(SonarConfig(physics_version="physical")).physics_version == "legacy"


def test_a_format_1_survey_view_bank_is_refused(tmp_path):
    """A bank of format 1 (crops rendered in 'legacy' whatever the views' physics) is refused with
    the command that remakes it, before its checkpoint or rows are read."""
    from planning.evaluation.assets import AssetError
    from planning.evaluation.survey_views import BANK_FORMAT, ReplaySurveyViews

    shipped = np.load(REPO_ROOT / "assets" / "features" / "sv.survey-views.npz", allow_pickle=False)
    assert str(shipped["format"]) == BANK_FORMAT == "planning.survey-views/2"
    old = tmp_path / "old.npz"
    np.savez(old, **{**{key: shipped[key] for key in shipped.files}, "format": np.array("planning.survey-views/1")})
    with pytest.raises(AssetError, match=r"survey-views/1.*python -m planning survey-views"):
        ReplaySurveyViews(old, assets=None, plan=None, table_rows=np.arange(3))
