"""Survey configuration: presets side by side, validation with one-line errors."""

import dataclasses

import pytest

from sonarsim import ConfigError

from planning import PRESETS, FirstK, LinePlacement, RandomK, SurveyConfig, describe_presets, make_policy


def test_presets_hold_the_documented_values():
    """paper is the paper's text; authors-code differs in spacing, range, radii and contact rule."""
    paper, authors = SurveyConfig.paper(), SurveyConfig.authors_code()
    assert (paper.region_width_m, paper.region_height_m, paper.target_count) == (1200.0, 1200.0, 16)
    assert (paper.line_spacing_m, paper.sensor_range_m, paper.lawnmower_turn_radius_m) == (100.0, 50.0, 15.0)
    assert (paper.speed_mps, paper.survey_altitude_m, paper.reacquisition_altitude_m) == (2.0, 10.0, 3.0)
    assert (paper.view_count, paper.oid_pass_length_m, paper.oid_radius_m) == (6, 75.0, 12.0)
    assert paper.vertical_speed_mps is None and paper.dive_time_s == 0.0
    assert (authors.line_spacing_m, authors.sensor_range_m) == (60.0, 30.0)
    assert (authors.lawnmower_turn_radius_m, authors.reacquisition_turn_radius_m) == (4.0, 10.0)
    assert authors.line_placement is LinePlacement.EDGES and authors.waypoint_spacing_m == 50.0
    assert set(PRESETS) == {"paper", "authors-code"}
    table = describe_presets()
    assert "line_spacing_m *" in table and "speed_mps" in table


@pytest.mark.parametrize(
    "fields, fragment",
    [
        pytest.param({"speed_mps": -2.0}, "speed_mps must be > 0 (got -2.0)", id="negative-speed"),
        pytest.param({"speed_mps": 0.0}, "speed_mps must be > 0", id="zero-speed"),
        pytest.param({"vertical_speed_mps": -1.0}, "vertical_speed_mps must be > 0", id="negative-vertical-speed"),
        pytest.param({"view_count": 0}, "view_count must be an integer >= 1 (got 0)", id="k-zero"),
        pytest.param({"view_count": 2.5}, "view_count must be an integer", id="k-float"),
        pytest.param({"target_count": 0}, "target_count must be an integer >= 1", id="no-targets"),
        pytest.param({"line_spacing_m": 120.0}, "leaves gaps", id="spacing-too-wide"),
        pytest.param({"overlap_fraction": 1.0}, "overlap_fraction must be in [0, 1)", id="overlap-1"),
        pytest.param({"nadir_gap_m": 60.0}, "nadir_gap_m must be < sensor_range_m", id="gap-past-range"),
        pytest.param({"line_placement": "diagonal"}, "line_placement must be one of inset, edges", id="bad-placement"),
        pytest.param({"region_width_m": float("nan")}, "region_width_m must be a finite number", id="nan-width"),
        pytest.param({"oid_radius_m": -12.0}, "oid_radius_m must be > 0", id="negative-radius"),
    ],
)
def test_bad_values_raise_one_line(fields, fragment):
    """Each bad value raises a one-line ConfigError naming it and the fix."""
    with pytest.raises(ConfigError) as error:
        dataclasses.replace(SurveyConfig.paper(), **fields)
    assert fragment in str(error.value) and "\n" not in str(error.value)


def test_unknown_preset_and_field():
    """An unknown preset or field raises a one-line ConfigError listing the choices."""
    with pytest.raises(ConfigError, match="unknown preset 'fast': choose one of paper, authors-code"):
        SurveyConfig.from_preset("fast")
    with pytest.raises(ConfigError, match="unknown SurveyConfig field"):
        SurveyConfig.from_preset("paper", warp_speed=9)


def test_from_preset_overrides_and_strings():
    """from_preset replaces given fields (None keeps the preset's) and accepts enum strings."""
    config = SurveyConfig.from_preset("authors-code", speed_mps=1.5, target_count=None, line_placement="inset")
    assert config.speed_mps == 1.5 and config.target_count == 16
    assert config.line_placement is LinePlacement.INSET
    assert config.to_dict()["line_placement"] == "inset"


@pytest.mark.parametrize(
    "build",
    [
        pytest.param(lambda: FirstK(0), id="first-0"),
        pytest.param(lambda: RandomK(-1), id="random-negative"),
        pytest.param(lambda: make_policy("first-k"), id="first-k-without-k"),
        pytest.param(lambda: make_policy("greedy"), id="unknown-policy"),
        pytest.param(lambda: make_policy("exhaustive", 3), id="k-for-exhaustive"),
    ],
)
def test_bad_policies_raise_one_line(build):
    """K < 1 or a missing / unknown policy raises a one-line ConfigError (planning's, or learn's from the
    policies themselves, which live in ``learn.rl.view_policies``)."""
    from sonarsim.core.errors import ConfigError as PolicyConfigError

    with pytest.raises((ConfigError, PolicyConfigError)) as error:
        build()
    assert "\n" not in str(error.value)
