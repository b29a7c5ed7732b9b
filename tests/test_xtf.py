"""XTF export (sonarsim.survey.xtf): a short rendered line read back by readers we did not write
(pyxtf and its helpers; pingverter), intensities and positions compared with the store."""

import math

import numpy as np
import pytest

from sonarsim.survey.spec import SurveyLine, SurveySpec, SwathConfig
from sonarsim.survey.store import open_survey, read_line, render_survey
from sonarsim.survey.xtf import channel_weight, compass_heading_deg, write_xtf

pyxtf = pytest.importorskip("pyxtf")


@pytest.fixture(scope="module")
def short_line(tmp_path_factory):
    """A 3 m north-east line (56 pings) at 20 m range, with vehicle motion, rendered into a store
    (float32, so the store holds exactly what the XTF is asked to carry)."""
    config = SwathConfig(range_m=20.0, bin_size_m=0.1)
    spec = SurveySpec(lines=(SurveyLine((30.0, 30.0), (32.1, 32.1)),), region_m=(0, 0, 60, 60), seed=4,
                      start_time_s=3600.5)
    out = tmp_path_factory.mktemp("xtf") / "survey.zarr"
    render_survey(spec, config, out, device="cpu", dtype="float32")
    group = open_survey(out)
    return config, read_line(group, 0), int(group.attrs["crs_epsg"])


def _write(short_line, tmp_path, **kwargs):
    config, line, epsg = short_line
    return write_xtf(tmp_path / "line.xtf", line.port, line.starboard, line.nav, config, epsg=epsg, **kwargs)


@pytest.mark.parametrize("nav_units, code, fields", [
    pytest.param("latlon", 3, ("lon_deg", "lat_deg"), id="latlon"),
    pytest.param("utm", 0, ("easting_m", "northing_m"), id="utm"),
])
@pytest.mark.parametrize("sample_format", ["float32", "uint16"])
def test_xtf_round_trip_through_pyxtf(short_line, tmp_path, sample_format, nav_units, code, fields):
    """pyxtf reads two side scan channels, every ping, the samples per channel, the navigation
    (WGS 84 longitude/latitude or UTM easting/northing, as NavUnits says) and attitude; the
    header names the CRS; the samples equal ours within the format's quantisation."""
    config, line, epsg = short_line
    path = _write(short_line, tmp_path, sample_format=sample_format, nav_units=nav_units)
    header, packets = pyxtf.xtf_read(str(path))
    pings = packets[pyxtf.XTFHeaderType.sonar]
    count, bins = line.port.shape
    assert header.channel_count() == 2 and header.NumberOfSonarChannels == 2 and header.NavUnits == code
    assert bytes(header.ProjectionType).rstrip(b"\0") == f"EPSG:{epsg}".encode() and bytes(header.SpheriodType).startswith(b"WGS84")
    assert [int(c.TypeOfChannel) for c in header.sonar_info] == [1, 2]  # port, starboard
    assert len(pings) == count
    for i, ping in enumerate(pings):
        assert ping.PingNumber == i and ping.NumChansToFollow == 2
        assert [c.NumSamples for c in ping.ping_chan_headers] == [bins, bins]
        for xtf_field, ours in (("SensorXcoordinate", fields[0]), ("SensorYcoordinate", fields[1]),
                                ("ShipXcoordinate", fields[0]), ("ShipYcoordinate", fields[1])):
            assert getattr(ping, xtf_field) == line.nav[ours][i]  # float64 fields: exact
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
        weight = pings[0].ping_chan_headers[channel].Weight
        if sample_format == "float32":
            assert weight == 0 and np.array_equal(theirs, ours.astype(np.float32))
        else:
            assert weight == channel_weight(ours) > 0
            assert np.abs(theirs * 2.0**-weight - ours).max() <= 0.5 * 2.0**-weight + 1e-12
            assert theirs.max() > 32767  # the weight uses the 16 bits


def test_pyxtf_concatenate_channel_weighted_gives_our_intensities(short_line, tmp_path):
    """The default XTF (float samples, Weight 0) read with pyxtf's own helper,
    ``concatenate_channel(..., weighted=True)``, gives our waterfall of each side exactly (newest
    ping first, as the helper stacks them; port far range first). (On uint16 samples with a
    positive Weight it returned all zeros.)"""
    _, line, _ = short_line
    header, packets = pyxtf.xtf_read(str(_write(short_line, tmp_path)))
    pings = packets[pyxtf.XTFHeaderType.sonar]
    for channel, ours in ((0, line.port[:, ::-1]), (1, line.starboard)):
        weighted = pyxtf.concatenate_channel(pings, header, channel, weighted=True)
        assert weighted.shape == ours.shape
        np.testing.assert_array_equal(weighted[::-1], ours.astype(np.float32))
        assert (weighted > 0).mean() > 0.5  # most bins hold an echo: the comparison is not of zeros


def test_uint16_weight_follows_the_format_definition(short_line, tmp_path):
    """On uint16 samples the intensity is sample * 2**-Weight (the XTF definition): pyxtf's
    unweighted helper scaled in floating point gives ours within half a quantum."""
    _, line, _ = short_line
    header, packets = pyxtf.xtf_read(str(_write(short_line, tmp_path, sample_format="uint16")))
    pings = packets[pyxtf.XTFHeaderType.sonar]
    for channel, ours in ((0, line.port[:, ::-1]), (1, line.starboard)):
        raw = pyxtf.concatenate_channel(pings, header, channel, weighted=False)[::-1].astype(np.float64)
        weight = pings[0].ping_chan_headers[channel].Weight
        assert np.abs(raw * 2.0**-weight - ours).max() <= 0.5 * 2.0**-weight + 1e-12


def _pingverter_rows(path, tmp_path):
    """pingverter 2.1.7's parse of every sonar packet, before its metadata repair."""
    import struct

    from pingverter.xtf_class import xtf

    reader = xtf(str(path))
    reader.metaDir = str(tmp_path)
    reader._getFileLen()
    reader._parseFileHeader()
    rows, offset = [], reader.file_header_size
    with open(path, "rb") as f:
        while offset < reader.file_len:
            f.seek(offset)
            head = f.read(256)
            size = struct.unpack_from("<I", head, 10)[0]
            rows.append(reader._parse_sonar_record(offset, head, 2, size, f))
            offset += size
    return rows


def test_pingverter_reads_the_first_channel_and_the_positions(short_line, tmp_path):
    """pingverter 2.1.7's XTF parser, on our file: the port channel's geometry (bin size, ping
    period, sample count) and every ping's position (its latitude/longitude ours, its own UTM
    projection of them our easting/northing within 1 mm, in our EPSG zone), heading and altitude.
    Its starboard row is what it reads at byte 320 of the packet, where XTF puts the port samples:
    the reason its ``xtf2pingmapper`` fails (next test)."""
    pytest.importorskip("pingverter", reason="pingverter is not installed (pip install pingverter==2.1.7)")
    config, line, epsg = short_line
    rows = _pingverter_rows(_write(short_line, tmp_path), tmp_path)
    assert len(rows) == len(line.port)
    for i, (port, starboard) in enumerate(rows):
        assert port["beam"] == 2 and port["ping_cnt"] == config.bin_count
        assert port["pixM"] == pytest.approx(config.bin_size_m, rel=1e-6)
        assert port["seconds_per_ping"] == pytest.approx(config.ping_period_s, rel=1e-6)
        assert (port["lat"], port["lon"]) == (line.nav["lat_deg"][i], line.nav["lon_deg"][i])
        assert abs(port["e"] - line.nav["easting_m"][i]) < 1e-3 and abs(port["n"] - line.nav["northing_m"][i]) < 1e-3
        assert port["instr_heading"] == pytest.approx(compass_heading_deg(line.nav["heading_rad"][i]), abs=1e-4)
        assert port["altitude"] == pytest.approx(line.nav["altitude_m"][i], abs=1e-5)
        # its starboard "SecondsPerPing" (byte 20 of a header it reads at byte 320) is our port sample 5
        assert starboard["seconds_per_ping"] == float(line.port[i, ::-1].astype(np.float32)[5])


@pytest.mark.xfail(strict=True, reason="pingverter 2.1.7 reads a packet's channel headers as contiguous (256 + 64 k) "
                                       "and all samples after them; XTF puts each channel's samples after its own "
                                       "header (docs/formats.md). Strict: passes, and so fails, once pingverter reads "
                                       "XTF's layout")
@pytest.mark.parametrize("sample_format", ["float32", "uint16"])
def test_pingverter_xtf2pingmapper_reads_intensities_and_positions(short_line, tmp_path, sample_format):
    """pingverter's ``xtf2pingmapper`` reads every ping of both sides: our positions, and at each
    row's sample offset our samples (port far range first)."""
    pytest.importorskip("pingverter", reason="pingverter is not installed (pip install pingverter==2.1.7)")
    from pingverter import xtf2pingmapper

    _, line, _ = short_line
    path = _write(short_line, tmp_path, sample_format=sample_format)
    reader = xtf2pingmapper(str(path), str(tmp_path / "pingverter"))
    table = reader.header_dat
    data = path.read_bytes()
    for beam, ours in ((2, line.port[:, ::-1]), (3, line.starboard)):
        side = table[table["beam"] == beam].sort_values("ping_number")
        assert len(side) == len(ours)
        np.testing.assert_allclose(side["lat"].to_numpy(), line.nav["lat_deg"])
        np.testing.assert_allclose(side["e"].to_numpy(), line.nav["easting_m"], atol=1e-3)
        for i, row in enumerate(side.itertuples()):
            start = row.index + row.son_offset
            theirs = np.frombuffer(data[start:start + row.ping_cnt * row.bytes_per_sample], reader.sample_dtype)
            expected = ours[i].astype(np.float32) if sample_format == "float32" else None
            if expected is None:
                weight = channel_weight(ours)
                expected = np.clip(np.rint(ours[i] * 2.0**weight), 0, 65535)
            np.testing.assert_array_equal(theirs.astype(np.float64), expected.astype(np.float64))


def test_xtf_records_the_sensors_frequency(short_line, tmp_path):
    """The XTF's channel information and every ping's channel headers carry the sonar's frequency
    (a 455 kHz side imaging preset's, not the fixed 900 kHz of before), as pyxtf reads them."""
    from sonarsim.physics.sensors import SENSOR_PRESETS

    config, line, epsg = short_line
    config = SENSOR_PRESETS["humminbird-si-455"].swath_config(config)
    assert config.frequency_khz == 455.0
    path = write_xtf(tmp_path / "line.xtf", line.port, line.starboard, line.nav, config, epsg=epsg)
    header, packets = pyxtf.xtf_read(str(path))
    assert [header.ChanInfo[k].Frequency for k in range(2)] == [455.0, 455.0]
    assert {chan.Frequency for ping in packets[pyxtf.XTFHeaderType.sonar] for chan in ping.ping_chan_headers} == {455}


def test_xtf_note_names_the_survey_physics(short_line, tmp_path):
    """The file header's NoteString names the survey physics of a 'physical-2' line (the glint), as
    pyxtf reads it; a 'legacy' line keeps the first note, byte for byte."""
    config, line, epsg = short_line
    notes = {}
    for version in ("legacy", "physical-2"):
        path = write_xtf(tmp_path / f"{version}.xtf", line.port, line.starboard, line.nav,
                         config.replace(physics_version=version), epsg=epsg)
        header, _ = pyxtf.xtf_read(str(path))
        notes[version] = bytes(header.NoteString).rstrip(b"\0").decode("ascii")
    assert notes["legacy"] == "simulated survey line (sonarsim swath)"
    assert notes["physical-2"] == "simulated survey line (sonarsim swath, physics physical-2)"
