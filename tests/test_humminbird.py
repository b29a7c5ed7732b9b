"""The Humminbird reader (``sonarsim.real.humminbird``) and ``python -m sonarsim import`` into a survey store:
on small synthetic recordings written here in the format (always), and against pingverter's reading
of the real recording that ``scripts/fetch_real_data.sh`` fetches (skipped when it is not cached)."""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from sonarsim.cli import main
from sonarsim.real.humminbird import (
    EARTH_RADIUS_M, LATITUDE_FACTOR, lonlat_from_humminbird, pixel_size_m, read_recording, sound_speed_mps,
)
from sonarsim.survey.spec import EPOCH
from sonarsim.survey.store import open_survey, read_line

REAL_DAT = Path(os.environ.get("SONARSIM_REAL_CACHE", Path.home() / ".cache/sonarsim/real")) / "test.DAT"
START_UNIX_S = 1382657324
LON_DEG, LAT_DEG = -111.5, 36.9


def humminbird_units(lon_deg: float, lat_deg: float) -> tuple[int, int]:
    """Easting, northing of a position, the inverse of the format's formula (module docstring)."""
    easting = math.radians(lon_deg) * EARTH_RADIUS_M
    spherical = math.atan(math.tan(math.radians(lat_deg)) / LATITUDE_FACTOR)
    northing = EARTH_RADIUS_M * math.log(math.tan((spherical + math.pi / 2) / 2))
    return round(easting), round(northing)


def _record(tag_values: list[tuple[int, int, int]], samples: np.ndarray) -> bytes:
    """One .SON record: start, tagged fields (tag, value, signed), sample count, end, samples."""
    out = bytearray(b"\xc0\xde\xab\x21")
    for tag, value, signed in tag_values:
        out += bytes([tag]) + (value.to_bytes(4, "big", signed=bool(signed)) if tag >= 128 else bytes([value]))
    out += bytes([160]) + len(samples).to_bytes(4, "big") + bytes([0x21])
    return bytes(out) + samples.astype(np.uint8).tobytes()


def write_recording(folder: Path, pings: int = 6, samples: int = 200, seed: int = 0, *, idx: bool = True,
                    depth_step: int = 1):
    """A small recording NAME.DAT + NAME/B002, B003 .SON/.IDX; returns (dat path, expected values)."""
    rng = np.random.default_rng(seed)
    dat = bytearray(64)
    dat[1] = 0  # fresh water
    e0, n0 = humminbird_units(LON_DEG, LAT_DEG)
    dat[20:24] = START_UNIX_S.to_bytes(4, "big")
    dat[24:28] = e0.to_bytes(4, "big", signed=True)
    dat[28:32] = n0.to_bytes(4, "big", signed=True)
    dat[32:42] = b"R00001.SON"
    dat[44:48] = (2 * pings).to_bytes(4, "big")
    path = folder / "rec.DAT"
    path.write_bytes(bytes(dat))
    (folder / "rec").mkdir()
    expected = {"samples": {}, "time_ms": np.arange(pings) * 50, "easting": e0 + 3 * np.arange(pings),
                "northing": n0 - 2 * np.arange(pings), "heading": 1977 + np.arange(pings), "speed": 27,
                "depth": 18 + depth_step * np.arange(pings)}
    for beam, side in ((2, "port"), (3, "starboard")):
        son, index = bytearray(), bytearray()
        expected["samples"][side] = rng.integers(0, 256, (pings, samples))
        for i in range(pings):
            tags = [(128, 2 * i + beam - 2, 0), (129, int(expected["time_ms"][i]), 0),
                    (130, int(expected["easting"][i]), 1), (131, int(expected["northing"][i]), 1),
                    (132, (1 << 16) | int(expected["heading"][i]), 0), (133, (1 << 16) | 27, 0),
                    (135, int(expected["depth"][i]), 0), (80, beam, 0), (81, 10, 0), (146, 455000, 0),
                    (86, 100, 0), (87, 90, 0)]
            index += struct.pack(">II", int(expected["time_ms"][i]), len(son))
            son += _record(tags, expected["samples"][side][i])
        (folder / "rec" / f"B00{beam}.SON").write_bytes(bytes(son))
        if idx:
            (folder / "rec" / f"B00{beam}.IDX").write_bytes(bytes(index))
    return path, expected


def test_reader_reads_every_field_and_sample_of_a_synthetic_recording(tmp_path):
    path, expected = write_recording(tmp_path)
    recording = read_recording(path)
    assert recording.dat.water_type == "fresh" and recording.dat.unix_time_s == START_UNIX_S
    assert recording.dat.name == "R00001.SON"
    for side in ("port", "starboard"):
        channel = getattr(recording, side)
        assert channel.header_bytes == 4 + 8 * 5 + 4 * 2 + 5 + 1  # start, 8 long and 4 short fields, count, end
        np.testing.assert_array_equal(channel.samples, expected["samples"][side])
        for name in ("time_ms", "easting", "northing", "heading", "depth"):
            np.testing.assert_array_equal(channel.fields[name], expected[name])
        assert np.all(channel.fields["speed"] == 27) and np.all(channel.fields["frequency_hz"] == 455000)


def test_position_formula_inverts_and_pixel_size_matches_the_format():
    e, n = humminbird_units(LON_DEG, LAT_DEG)
    lon, lat = lonlat_from_humminbird(e, n)
    # one Humminbird unit is a metre on the sphere: rounding moves the position by under a metre
    assert abs(lon - LON_DEG) * 111e3 * math.cos(math.radians(LAT_DEG)) < 1.0 and abs(lat - LAT_DEG) * 111e3 < 1.0
    c = sound_speed_mps(10.0, 1.0)
    assert c == pytest.approx(1448.43, abs=0.01)
    # pixel = 2 asin(c / (L f)) / pi: the 3 dB beam angle spread over a quarter turn
    assert pixel_size_m(455.0, c) == pytest.approx(2 * math.asin(c / (0.108 * 455e3)) / math.pi)


def test_import_writes_a_survey_store_of_the_recording(tmp_path, capsys):
    path, expected = write_recording(tmp_path, pings=8, samples=200)
    out = tmp_path / "real.zarr"
    assert main(["import", str(path), "--out", str(out), "--png", str(tmp_path / "w.png")]) == 0
    line = read_line(open_survey(out), 0)
    np.testing.assert_array_equal(line.port, expected["samples"]["port"].astype(np.float32))
    np.testing.assert_array_equal(line.starboard, expected["samples"]["starboard"].astype(np.float32))
    lon, lat = lonlat_from_humminbird(expected["easting"], expected["northing"])
    np.testing.assert_allclose(line.nav["lon_deg"], lon, rtol=0, atol=1e-12)
    np.testing.assert_allclose(line.nav["lat_deg"], lat, rtol=0, atol=1e-12)
    assert line.nav["x_m"][0] == pytest.approx(0.0, abs=1e-6) and line.nav["y_m"][0] == pytest.approx(0.0, abs=1e-6)
    # consecutive pings 3 units east and 2 south: about 3 m east and 2 m south (scale 1/cos(lat) at most)
    assert np.all(np.diff(line.nav["x_m"]) > 2.0) and np.all(np.diff(line.nav["y_m"]) < -1.5)
    np.testing.assert_allclose(line.nav["altitude_m"], expected["depth"] / 10.0)
    np.testing.assert_allclose(line.nav["heading_rad"], np.pi / 2 - np.radians(expected["heading"] / 10.0))
    np.testing.assert_allclose(line.nav["time_s"], START_UNIX_S + expected["time_ms"] / 1000 - EPOCH.timestamp())
    np.testing.assert_allclose(line.nav["along_m"], 2.7 * expected["time_ms"] / 1000, atol=1e-6)  # times ~1e8 s
    group = open_survey(out)
    bin_m = group.attrs["config"]["bin_size_m"]
    assert bin_m == pytest.approx(pixel_size_m(455.0, sound_speed_mps(10.0, 1.0)))
    centre = (np.arange(200) + 0.5) * bin_m
    np.testing.assert_array_equal(line.labels_port == 3, centre[None, :] < line.nav["altitude_m"][:, None])
    assert group.attrs["source"]["format"] == "humminbird" and group.attrs["crs_epsg"] == 32612
    import xarray as xr

    ds = xr.open_zarr(out, group="line_000")
    np.testing.assert_array_equal(ds["port"].values, line.port)
    assert (tmp_path / "w.png").stat().st_size > 0


@pytest.mark.parametrize("damage", ["no_son", "cut_record", "idx_disagrees", "bad_dat"])
def test_import_refuses_a_damaged_recording_in_one_line(tmp_path, capsys, damage):
    path, _ = write_recording(tmp_path)
    son = tmp_path / "rec" / "B003.SON"
    if damage == "no_son":
        son.unlink()
    elif damage == "cut_record":
        son.write_bytes(son.read_bytes()[:-5])
    elif damage == "idx_disagrees":
        idx = tmp_path / "rec" / "B002.IDX"
        idx.write_bytes(idx.read_bytes()[:-4] + b"\0\0\0\1")
    else:
        path.write_bytes(path.read_bytes()[:40])
    assert main(["import", str(path), "--out", str(tmp_path / "s.zarr"), "--png", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert not (tmp_path / "s.zarr").exists() and not (tmp_path / "s.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec", "rec.DAT"]  # no staging left


@pytest.mark.skipif(not REAL_DAT.is_file(), reason="real recording not cached: bash scripts/fetch_real_data.sh")
def test_reader_agrees_with_pingverter_on_the_real_recording(tmp_path, capsys):
    pd = pytest.importorskip("pandas")
    pingverter = pytest.importorskip("pingverter")
    pingverter.hum2pingmapper(str(REAL_DAT), str(tmp_path / "pv"))
    capsys.readouterr()
    recording = read_recording(REAL_DAT)
    out = tmp_path / "real.zarr"
    assert main(["import", str(REAL_DAT), "--out", str(out)]) == 0
    line = read_line(open_survey(out), 0)
    for side, name in (("port", "B002_ss_port"), ("starboard", "B003_ss_star")):
        meta = pd.read_csv(tmp_path / "pv" / "meta" / f"{name}_meta.csv")
        channel = getattr(recording, side)
        assert len(meta) == len(channel.offsets) == 3453
        f = channel.fields
        np.testing.assert_array_equal(meta["record_num"], f["record_num"])
        np.testing.assert_array_equal(meta["index"], channel.offsets)
        np.testing.assert_array_equal(meta["son_offset"], channel.header_bytes)
        np.testing.assert_array_equal(meta["ping_cnt"], f["sample_count"])
        np.testing.assert_allclose(meta["time_s"], f["time_ms"] / 1000)
        np.testing.assert_allclose(meta["instr_heading"], f["heading"] / 10)
        np.testing.assert_allclose(meta["speed_ms"], f["speed"] / 10)
        np.testing.assert_allclose(meta["inst_dep_m"], f["depth"] / 10)
        np.testing.assert_allclose(meta["pixM"], open_survey(out).attrs["config"]["bin_size_m"], rtol=1e-12)
        if side == "port":  # the store's navigation is the port records'
            np.testing.assert_allclose(line.nav["lat_deg"], meta["lat"], rtol=0, atol=1e-9)
            np.testing.assert_allclose(line.nav["lon_deg"], meta["lon"], rtol=0, atol=1e-9)
            np.testing.assert_allclose(line.nav["easting_m"], meta["e"], rtol=0, atol=1e-3)
            np.testing.assert_allclose(line.nav["northing_m"], meta["n"], rtol=0, atol=1e-3)
        # the samples at the offsets pingverter reports are the store's
        raw = np.frombuffer((REAL_DAT.with_suffix("") / f"{name[:4]}.SON").read_bytes(), np.uint8)
        stored = getattr(line, side)
        for i in (0, 1234, 3452):
            start, count = int(meta["index"][i] + meta["son_offset"][i]), int(meta["ping_cnt"][i])
            np.testing.assert_array_equal(stored[i, :count], raw[start:start + count])
