"""Sensor presets and absorption: the published formulas, and what the presets feed (no rendering)."""

from __future__ import annotations

import math

import pytest

from sonarsim.physics.absorption import absorption_db_per_m, francois_garrison_db_per_km
from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.physics.sensors import SENSOR_PRESETS, SensorSpec, Water, sensor_preset
from sonarsim.survey.spec import SwathConfig

GRID = [(f, t, s, d) for f in (10.0, 30.0, 100.0, 200.0, 455.0, 900.0, 1000.0) for t in (0.0, 5.0, 10.0, 15.0, 20.0, 25.0)
        for s in (30.0, 35.0) for d in (0.0, 100.0, 1000.0)]


def test_francois_garrison_and_ainslie_mccolm_agree_within_ten_percent():
    """Two independently coded published formulas (Francois & Garrison 1982; Ainslie & McColm 1998, a
    simplified fit of the same data) agree within 10 % from 10 kHz to 1 MHz, 0 to 25 C, 30 to 35 PSU,
    0 to 1000 m: a wrong coefficient in either would show."""
    for f, t, s, d in GRID:
        fg = absorption_db_per_m(f, temperature_c=t, salinity_psu=s, depth_m=d)
        am = absorption_db_per_m(f, temperature_c=t, salinity_psu=s, depth_m=d, formula="ainslie-mccolm")
        assert abs(fg - am) / fg < 0.10, (f, t, s, d, fg, am)


def test_francois_garrison_pure_water_term_is_continuous_at_20_c():
    """F&G give the pure-water coefficient by two cubics (T <= 20 C and T > 20 C) that meet at 20 C."""
    below = francois_garrison_db_per_km(900.0, 20.0, 35.0, 0.0)
    above = francois_garrison_db_per_km(900.0, 20.0 + 1e-9, 35.0, 0.0)
    assert above == pytest.approx(below, rel=1e-3)


def test_absorption_at_900_khz_matches_the_physical_models_value():
    """900 kHz in 10 C sea water at the surface: about 0.3 dB/m, the value SonarConfig.physical() uses."""
    assert absorption_db_per_m(900.0, temperature_c=10.0, salinity_psu=35.0, depth_m=0.0) == pytest.approx(
        SonarConfig.physical().absorption_db_per_m, abs=0.01)


def test_absorption_grows_with_frequency_and_falls_with_salinity():
    """Absorption rises with frequency; fresh water (S = 0) keeps only the viscous term, lower."""
    values = [absorption_db_per_m(f) for f in (100.0, 200.0, 455.0, 900.0)]
    assert values == sorted(values)
    assert absorption_db_per_m(100.0, salinity_psu=0.0) < 0.2 * absorption_db_per_m(100.0, salinity_psu=35.0)


@pytest.mark.parametrize("kwargs", [dict(frequency_khz=-5.0), dict(frequency_khz=100.0, temperature_c=80.0),
                                    dict(frequency_khz=100.0, formula="thorp")], ids=["negative-f", "hot", "formula"])
def test_absorption_refuses_bad_input(kwargs):
    """Out-of-range inputs raise ConfigError naming the field."""
    f = kwargs.pop("frequency_khz")
    with pytest.raises(ConfigError):
        absorption_db_per_m(f, **kwargs)


def test_presets_name_their_source_and_the_fields_it_does_not_state():
    """Every preset has a source and lists its assumed fields; the three kinds the project needs exist."""
    for spec in SENSOR_PRESETS.values():
        assert spec.source
        assert set(spec.assumed) <= {f for f in SensorSpec.__dataclass_fields__}
    assert SENSOR_PRESETS["oid-900"].frequency_khz == 900.0
    assert {SENSOR_PRESETS[n].frequency_khz for n in ("klein-3900-445", "klein-3900-900")} == {445.0, 900.0}
    assert {SENSOR_PRESETS[n].frequency_khz for n in ("humminbird-si-455", "humminbird-si-800")} == {455.0, 800.0}


def test_product_presets_cite_the_page_that_confirms_them_and_mark_the_rest_assumed():
    """A preset named after a product cites the public page its confirmed numbers were checked
    against (a URL in ``source``), and every field that page did not confirm is listed as assumed:
    of the data-sheet fields only the frequency was confirmed, so the beam widths, tilt and range
    are assumed, and the source text says so."""
    sheet_fields = {"beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m"}
    for name, spec in SENSOR_PRESETS.items():
        if spec.source.startswith("none"):
            continue
        assert "https://" in spec.source or "http://" in spec.source, name
        assert "frequency_khz" not in spec.assumed, name
        assert sheet_fields <= set(spec.assumed), name
        assert "assumption" in spec.source, name


def test_default_preset_feeds_the_default_sonar_unchanged():
    """oid-900 replaces SonarConfig.physical()'s sensor fields with their own values (absorption aside,
    which follows the water), so a scenario naming it sees today's sonar."""
    base = SonarConfig.physical()
    fed = sensor_preset("oid-900").replace(absorption_db_per_m=base.absorption_db_per_m).sonar_config(base)
    assert fed == base


def test_sensor_fields_feed_the_sonar_and_survey_configs_and_absorption_follows_frequency():
    """A preset's beam, sonar-equation fields, range and bins land in SonarConfig and SwathConfig; its
    absorption is the formula's at its frequency in the given water."""
    water = Water(temperature_c=15.0, salinity_psu=35.0, depth_m=30.0)
    low, high = sensor_preset("klein-3900-445"), sensor_preset("klein-3900-900")
    sonar = low.sonar_config(SonarConfig.physical(), water)
    assert sonar.beam_width_horizontal_deg == low.beam_width_horizontal_deg
    assert sonar.beam_width_vertical_deg == low.beam_width_vertical_deg
    assert sonar.beam_tilt_deg == low.beam_tilt_deg
    assert sonar.noise_spectral_level_db == pytest.approx(-15.0 + 20.0 * math.log10(445.0))
    assert sonar.absorption_db_per_m == pytest.approx(water.absorption_db_per_m(445.0))
    assert high.sonar_config(SonarConfig.physical(), water).absorption_db_per_m > 2 * sonar.absorption_db_per_m
    swath = low.swath_config(SwathConfig(), water)
    assert (swath.range_m, swath.bin_size_m) == (low.range_m, low.bin_size_m)
    assert swath.absorption_db_per_m == sonar.absorption_db_per_m


def test_sensor_refuses_a_range_short_of_the_oid_window():
    """A sensor whose range ends before the OID view's far edge is refused, naming range_m."""
    with pytest.raises(ConfigError, match="range_m"):
        sensor_preset("oid-900").replace(range_m=5.0).sonar_config(SonarConfig.physical())


def test_sensors_command_lists_every_preset(capsys):
    """``sonarsim sensors`` prints each preset with its frequency and source."""
    from sonarsim.cli import main

    assert main(["sensors"]) == 0
    out = capsys.readouterr().out
    for name, spec in SENSOR_PRESETS.items():
        assert name in out and spec.source in out
