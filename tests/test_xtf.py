"""XTF export (sonarsim.xtf): a short rendered line read back by pyxtf, a reader we did not write."""

import math

import numpy as np
import pytest

from sonarsim.swath import SurveyLine, SurveySpec, SwathConfig
from sonarsim.swath_store import open_survey, read_line, render_survey
from sonarsim.xtf import channel_weight, compass_heading_deg, write_xtf

pyxtf = pytest.importorskip("pyxtf")


@pytest.fixture(scope="module")
def short_line(tmp_path_factory):
    """A 3 m north-east line (23 pings) at 20 m range, with vehicle motion, rendered into a store."""
    config = SwathConfig(range_m=20.0, bin_size_m=0.1)
    spec = SurveySpec(lines=(SurveyLine((30.0, 30.0), (32.1, 32.1)),), region_m=(0, 0, 60, 60), seed=4,
                      start_time_s=3600.5)
    out = tmp_path_factory.mktemp("xtf") / "survey.zarr"
    render_survey(spec, config, out, device="cpu")
    return config, read_line(open_survey(out), 0)


@pytest.mark.parametrize("sample_format", ["uint16", "float32"])
def test_xtf_round_trip_through_pyxtf(short_line, tmp_path, sample_format):
    """pyxtf reads two side scan channels, every ping, the samples per channel, the navigation and
    attitude, and samples equal ours within the sample format's quantisation (port far range first)."""
    config, line = short_line
    path = write_xtf(tmp_path / "line.xtf", line.port, line.starboard, line.nav, config, sample_format=sample_format)
    header, packets = pyxtf.xtf_read(str(path))
    pings = packets[pyxtf.XTFHeaderType.sonar]
    count, bins = line.port.shape
    assert header.channel_count() == 2 and header.NumberOfSonarChannels == 2
    assert [int(c.TypeOfChannel) for c in header.sonar_info] == [1, 2]  # port, starboard
    assert len(pings) == count
    for i, ping in enumerate(pings):
        assert ping.PingNumber == i and ping.NumChansToFollow == 2
        assert [c.NumSamples for c in ping.ping_chan_headers] == [bins, bins]
        assert ping.SensorXcoordinate == pytest.approx(line.nav["x_m"][i], abs=1e-9)
        assert ping.SensorYcoordinate == pytest.approx(line.nav["y_m"][i], abs=1e-9)
        assert ping.SensorHeading == pytest.approx(compass_heading_deg(line.nav["heading_rad"][i]), abs=1e-4)
        assert ping.SensorPrimaryAltitude == pytest.approx(line.nav["altitude_m"][i], abs=1e-5)
        assert ping.SensorRoll == pytest.approx(math.degrees(line.nav["roll_rad"][i]), abs=1e-5)
        assert ping.SensorPitch == pytest.approx(math.degrees(line.nav["pitch_rad"][i]), abs=1e-5)
        assert ping.ping_chan_headers[0].SlantRange == pytest.approx(config.range_m)
    assert abs(pings[0].SensorHeading - 45.0) < 2.0  # north-east, within the heading wander
    elapsed = (pings[-1].get_time() - pings[0].get_time()) / np.timedelta64(1, "ms") / 1000.0
    assert elapsed == pytest.approx(line.nav["time_s"][-1] - line.nav["time_s"][0], abs=0.011)
    for channel, ours in ((0, line.port[:, ::-1]), (1, line.starboard)):
        theirs = np.stack([p.data[channel] for p in pings]).astype(np.float64)
        if sample_format == "float32":
            assert np.array_equal(theirs, ours.astype(np.float32))
        else:
            weight = pings[0].ping_chan_headers[channel].Weight
            assert weight == channel_weight(ours)
            assert np.abs(theirs * 2.0**-weight - ours).max() <= 0.5 * 2.0**-weight + 1e-12
            assert theirs.max() > 32767  # the weight uses the 16 bits
