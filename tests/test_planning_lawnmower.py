"""Lawnmower: line placement, coverage by the swaths, hand-computed lengths, continuity."""

import dataclasses
import math

import numpy as np
import pytest

from planning import LinePlacement, SurveyConfig, coverage_fraction, line_positions_m, plan_lawnmower

PI = math.pi


def _small(**fields):
    """A small region with the paper's sensor and turns, for hand computation."""
    return dataclasses.replace(
        SurveyConfig.paper(), **{"region_width_m": 400.0, "region_height_m": 300.0, **fields}
    )


@pytest.mark.parametrize(
    "config, line_x_m",
    [
        pytest.param(SurveyConfig.paper(), np.arange(50.0, 1151.0, 100.0), id="paper-12-lines"),
        pytest.param(SurveyConfig.authors_code(), np.arange(0.0, 1201.0, 60.0), id="authors-code-21-lines"),
        pytest.param(_small(), [50.0, 150.0, 250.0, 350.0], id="small-inset"),
        pytest.param(_small(region_width_m=330.0), [50.0, 150.0, 250.0, 280.0], id="last-line-pulled-in"),
    ],
)
def test_line_positions(config, line_x_m):
    """Lines sit where the presets say (inset: half a spacing in; edges: on the edges)."""
    plan = plan_lawnmower(config)
    np.testing.assert_allclose([leg.start[0] for leg in plan.legs], line_x_m)


@pytest.mark.parametrize("preset", [SurveyConfig.paper, SurveyConfig.authors_code], ids=["paper", "authors-code"])
def test_presets_cover_the_whole_region(preset):
    """Both presets ensonify 100 % of the 1.2 km x 1.2 km region with 0 % overlap."""
    config = preset()
    plan = plan_lawnmower(config)
    assert coverage_fraction(plan.swaths, config.region_width_m, config.region_height_m, 5.0) == 1.0


@pytest.mark.parametrize(
    "fields, covered",
    [
        pytest.param({}, True, id="no-gap"),
        pytest.param({"nadir_gap_m": 5.0}, False, id="gap-at-0-overlap-leaves-strips"),
        pytest.param({"nadir_gap_m": 5.0, "line_spacing_m": 45.0}, True, id="gap-closed-by-spacing-range-minus-gap"),
        pytest.param({"overlap_fraction": 0.2, "line_spacing_m": None}, True, id="overlap-derived-spacing"),
    ],
)
def test_coverage_with_nadir_gap_and_overlap(fields, covered):
    """A nadir gap leaves strips unseen at 0 % overlap; spacing <= range - gap closes them."""
    config = _small(**fields)
    plan = plan_lawnmower(config)
    fraction = coverage_fraction(plan.swaths, config.region_width_m, config.region_height_m, 1.0)
    assert (fraction == 1.0) is covered
    if not covered:
        # Each of the 4 lines misses a 10 m strip under it: 40 m of 400 m (to about a grid step).
        assert fraction == pytest.approx(1 - 40 / 400, abs=0.015)


def test_overlap_derived_spacing():
    """With no explicit spacing, spacing = 2 * range * (1 - overlap)."""
    config = _small(overlap_fraction=0.2, line_spacing_m=None)
    assert config.resolved_line_spacing_m == pytest.approx(80.0)


@pytest.mark.parametrize(
    "config, line_count, length_m",
    [
        pytest.param(_small(), 4, 4 * 300 + 3 * (PI * 15 + 70), id="400x300-spacing100-r15"),
        pytest.param(
            _small(region_width_m=240.0, line_spacing_m=60.0, sensor_range_m=30.0,
                   line_placement=LinePlacement.EDGES, lawnmower_turn_radius_m=4.0),
            5, 5 * 300 + 4 * (PI * 4 + 52), id="240x300-edges-spacing60-r4",
        ),
        pytest.param(SurveyConfig.paper(), 12, 12 * 1200 + 11 * (PI * 15 + 70), id="paper"),
        pytest.param(SurveyConfig.authors_code(), 21, 21 * 1200 + 20 * (PI * 4 + 52), id="authors-code"),
    ],
)
def test_leg_count_and_length_by_hand(config, line_count, length_m):
    """Leg count and total length equal lines x H plus (lines - 1) turns of pi r + spacing - 2 r."""
    plan = plan_lawnmower(config)
    assert len(plan.legs) == line_count and len(plan.turns) == line_count - 1
    assert plan.length_m == pytest.approx(length_m, abs=1e-6)


def test_boustrophedon_order_and_continuity():
    """Starts north-west heading south, alternates direction, and each turn joins its lines."""
    plan = plan_lawnmower(SurveyConfig.paper())
    first = plan.legs[0]
    assert first.start[:2] == (50.0, 1200.0) and first.heading_rad == pytest.approx(-PI / 2)
    for index, leg in enumerate(plan.legs):
        assert leg.heading_rad == pytest.approx(-PI / 2 if index % 2 == 0 else PI / 2)
    for before, turn, after in zip(plan.legs[:-1], plan.turns, plan.legs[1:]):
        end = turn.end_pose
        assert math.dist(turn.start[:2], before.end[:2]) < 1e-9
        assert math.dist(end[:2], after.start[:2]) < 1e-6
        assert abs(math.remainder(end[2] - after.heading_rad, 2 * PI)) < 1e-9
    poses = plan.sample(2.0)
    assert np.hypot(*np.diff(poses[:, :2], axis=0).T).sum() == pytest.approx(plan.length_m, rel=1e-4)


@pytest.mark.parametrize(
    "point, inside",
    [
        pytest.param((0.0, 600.0), True, id="region-edge-at-range"),
        pytest.param((100.0, 600.0), True, id="other-edge-at-range"),
        pytest.param((50.0, 600.0), True, id="nadir"),
        pytest.param((100.5, 600.0), False, id="past-range"),
        pytest.param((50.0, -1.0), False, id="past-line-end"),
    ],
)
def test_swath_membership(point, inside):
    """A swath holds points up to the sensor range across-track, over the line's length."""
    swath = plan_lawnmower(SurveyConfig.paper()).swaths[0]
    assert bool(swath.contains(np.array([point]))[0]) is inside


def test_nadir_gap_excludes_points_under_the_track():
    """With a nadir gap, points closer to the track than the gap are not ensonified."""
    swath = plan_lawnmower(_small(nadir_gap_m=5.0)).swaths[0]
    inside = swath.contains(np.array([[50.0, 100.0], [53.0, 100.0], [56.0, 100.0], [44.0, 100.0]]))
    assert inside.tolist() == [False, False, True, True]


def test_line_positions_single_line_for_narrow_region():
    """A region narrower than a spacing gets one line down its middle."""
    np.testing.assert_allclose(line_positions_m(60.0, 100.0, LinePlacement.INSET), [30.0])
