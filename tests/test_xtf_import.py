"""XTF import (``sonarsim.real.xtf_import``, ``python -m sonarsim import FILE.xtf``): a line rendered,
written by our XTF writer and imported back equals the store it came from; a synthetic XTF packed
here (starboard channel listed first, 2-byte samples with a Weight, one ping with fewer samples,
UTM positions) is read by channel type, weight and CRS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sonarsim.cli import main
from sonarsim.world.geodesy import GeoFrame
from sonarsim.survey.spec import EPOCH, SurveyLine, SurveySpec, SwathConfig
from sonarsim.survey.store import open_survey, read_line, render_survey
from sonarsim.survey.xtf import CHAN_INFO, FILE_HEADER, MAX_CHANNELS_IN_HEADER, PING_CHAN_HEADER, PING_HEADER, write_xtf

pytest.importorskip("pyxtf")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    config = SwathConfig(range_m=20.0, bin_size_m=0.1)
    spec = SurveySpec(lines=(SurveyLine((30.0, 30.0), (32.1, 32.1)),), region_m=(0, 0, 60, 60), seed=4,
                      start_time_s=3600.5)
    out = tmp_path_factory.mktemp("xtfi") / "survey.zarr"
    render_survey(spec, config, out, device="cpu", dtype="float32")
    group = open_survey(out)
    return config, read_line(group, 0), int(group.attrs["crs_epsg"])


@pytest.mark.parametrize("sample_format, nav_units", [("float32", "latlon"), ("uint16", "utm")])
def test_round_trip_through_our_writer(rendered, tmp_path, sample_format, nav_units):
    config, line, epsg = rendered
    path = write_xtf(tmp_path / "line.xtf", line.port, line.starboard, line.nav, config, epsg=epsg,
                     sample_format=sample_format, nav_units=nav_units)
    out = tmp_path / "imported.zarr"
    assert main(["import", str(path), "--out", str(out)]) == 0
    group = open_survey(out)
    back = read_line(group, 0)
    assert group.attrs["config"]["bin_size_m"] == pytest.approx(config.bin_size_m, rel=1e-6)
    for side in ("port", "starboard"):
        ours, theirs = getattr(line, side), getattr(back, side)
        if sample_format == "float32":
            np.testing.assert_array_equal(theirs, ours)
        else:  # 2-byte samples: within half a quantisation step of the file's Weight
            from sonarsim.survey.xtf import channel_weight

            step = 2.0 ** -channel_weight(ours)
            assert np.abs(theirs - ours).max() <= 0.5 * step + 1e-6
    tol = 1e-9 if nav_units == "latlon" else 1e-7  # UTM back to degrees through PROJ
    np.testing.assert_allclose(back.nav["lon_deg"], line.nav["lon_deg"], rtol=0, atol=tol)
    np.testing.assert_allclose(back.nav["lat_deg"], line.nav["lat_deg"], rtol=0, atol=tol)
    np.testing.assert_allclose(np.cos(back.nav["heading_rad"] - line.nav["heading_rad"]), 1.0, atol=1e-9)
    for name in ("altitude_m", "roll_rad", "pitch_rad"):
        np.testing.assert_allclose(back.nav[name], line.nav[name], atol=1e-6)
    np.testing.assert_allclose(back.nav["time_s"], line.nav["time_s"], atol=0.0101)  # XTF's 1/100 s


def _synthetic_xtf(path, frame: GeoFrame, epsg: int):
    """Three pings, channels listed starboard first, uint16 samples with Weight 3, UTM positions;
    the second ping has 8 samples, the others 10. Returns the expected (port, starboard, utm)."""
    head = FILE_HEADER.pack(FileFormat=0x7B, SystemType=1, NavUnits=0, NumberOfSonarChannels=2,
                            ProjectionType=f"EPSG:{epsg}".encode(), SpheriodType=b"WGS84")
    common = dict(UniPolar=1, BytesPerSample=2, SampleFormat=3)
    chans = [CHAN_INFO.pack(TypeOfChannel=2, SubChannelNumber=0, ChannelName=b"stbd", **common),
             CHAN_INFO.pack(TypeOfChannel=1, SubChannelNumber=1, ChannelName=b"port", **common)]
    chans += [CHAN_INFO.pack()] * (MAX_CHANNELS_IN_HEADER - 2)
    data = bytearray(head + b"".join(chans))
    rng = np.random.default_rng(1)
    expected = {"port": np.zeros((3, 10)), "starboard": np.zeros((3, 10)), "e": [], "n": []}
    for i in range(3):
        n = 8 if i == 1 else 10
        raw = {side: rng.integers(0, 65535, n).astype("<u2") for side in ("starboard", "port")}
        x, y = 2.0 * i, -1.0 * i
        e, nn = frame.utm(np.array([x]), np.array([y]))
        expected["e"].append(e[0])
        expected["n"].append(nn[0])
        body = bytearray()
        for channel, side in enumerate(("starboard", "port")):
            body += PING_CHAN_HEADER.pack(ChannelNumber=channel, SlantRange=5.0 * n / 10, NumSamples=n, Weight=3)
            body += raw[side].tobytes()
            values = raw[side] * 2.0 ** -3
            expected[side][i, :n] = values[::-1] if side == "port" else values  # port far range first
        size = -(-(256 + len(body)) // 64) * 64
        data += PING_HEADER.pack(MagicNumber=0xFACE, HeaderType=0, NumChansToFollow=2, NumBytesThisRecord=size,
                                 Year=2026, Month=1, Day=1, Hour=0, Minute=0, Second=i, PingNumber=i,
                                 SensorXcoordinate=e[0], SensorYcoordinate=nn[0], SensorPrimaryAltitude=2.0,
                                 SensorHeading=90.0, SensorSpeed=2.0)
        data += body + b"\0" * (size - 256 - len(body))
    path.write_bytes(bytes(data))
    return expected


def test_synthetic_xtf_channels_by_type_weight_and_utm(tmp_path):
    frame = GeoFrame(41.55, -70.80)
    expected = _synthetic_xtf(tmp_path / "s.xtf", frame, frame.epsg)
    out = tmp_path / "s.zarr"
    assert main(["import", str(tmp_path / "s.xtf"), "--out", str(out)]) == 0
    line = read_line(open_survey(out), 0)
    np.testing.assert_array_equal(line.port, expected["port"].astype(np.float32))
    np.testing.assert_array_equal(line.starboard, expected["starboard"].astype(np.float32))
    assert np.all(line.labels_port[1, 8:] == 3) and np.all(line.labels_port[0, 8:] != 3)  # padding is no data
    np.testing.assert_allclose(line.nav["easting_m"], expected["e"], atol=1e-6)
    np.testing.assert_allclose(line.nav["northing_m"], expected["n"], atol=1e-6)
    np.testing.assert_allclose(line.nav["heading_rad"], 0.0, atol=1e-12)  # 90 deg from north: east
    np.testing.assert_allclose(line.nav["time_s"], [0.0, 1.0, 2.0], atol=1e-9)
    assert open_survey(out).attrs["config"]["bin_size_m"] == pytest.approx(0.5)


def test_damaged_xtf_is_refused_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.xtf"
    bad.write_bytes(b"\x7b\x01" + b"\0" * 100)
    assert main(["import", str(bad), "--out", str(tmp_path / "s.zarr")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "bad.xtf" in err[0]
    assert not (tmp_path / "s.zarr").exists()
