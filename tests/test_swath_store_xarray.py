"""The survey store read without our code: every group opens with xarray, as a CF-style dataset
whose values are our reader's, with geodetic navigation from the survey's origin."""

import datetime
import json

import numpy as np
import pytest

from sonarsim.core.errors import DatasetError
from sonarsim.survey.spec import EPOCH, SurveyLine, SurveySpec, SurveyTarget, SwathConfig
from sonarsim.survey.schema import GEO_FIELDS, NAV_FIELDS
from sonarsim.survey.store import line_count, open_survey, read_line, read_targets, render_survey
from sonarsim.world.targets import CLASS_NAMES, TargetSpec

xr = pytest.importorskip("xarray")
ORIGIN = (-33.85, 151.25)  # south of the equator, so the zone and hemisphere are not the defaults


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Two short lines (north-east, then west) and two targets, rendered at 20 m range."""
    config = SwathConfig(range_m=20.0, bin_size_m=0.1)
    block = TargetSpec("block", (1.2, 1.0, 0.6), yaw_rad=0.3)
    cylinder = TargetSpec("cylinder", (2.0, 0.5), yaw_rad=1.0)
    spec = SurveySpec(lines=(SurveyLine((30.0, 30.0), (32.1, 32.1)), SurveyLine((34.0, 40.0), (31.0, 40.0))),
                      targets=(SurveyTarget(block, 36.0, 28.0), SurveyTarget(cylinder, 28.0, 44.0, mu=2.0)),
                      region_m=(0, 0, 60, 60), seed=4, start_time_s=3600.5,
                      origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1])
    out = tmp_path_factory.mktemp("xr") / "survey.zarr"
    render_survey(spec, config, out, device="cpu", dtype="float32")
    return out, spec


def test_every_line_opens_in_xarray_with_dims_coords_units_and_our_values(store):
    """``xr.open_zarr(store, group="line_NNN")``: images on (ping, slant_range_m); ping time,
    along-track, local and geodetic navigation and slant range as coordinates with CF units;
    every value equal to ``read_line``'s; the time decoded as UTC from the survey epoch."""
    path, spec = store
    group = open_survey(path)
    assert line_count(group) == 2
    for index in range(2):
        ours = read_line(group, index)
        ds = xr.open_zarr(path, group=f"line_{index:03d}")
        count, bins = ours.port.shape
        assert dict(ds.sizes) == {"ping": count, "slant_range_m": bins}
        assert set(ds.data_vars) == {"port", "starboard", "labels_port", "labels_starboard"}
        for name in ("port", "starboard", "labels_port", "labels_starboard"):
            assert ds[name].dims == ("ping", "slant_range_m")
            np.testing.assert_array_equal(ds[name].values, getattr(ours, name))
        expected_coords = {"ping", "slant_range_m", "spatial_ref", *NAV_FIELDS, *GEO_FIELDS}
        assert set(ds.coords) == expected_coords
        for name in set(NAV_FIELDS) - {"time_s"} | set(GEO_FIELDS):
            assert ds[name].dims == ("ping",)
            np.testing.assert_array_equal(ds[name].values, ours.nav[name])
        times = EPOCH.replace(tzinfo=None) + np.array([datetime.timedelta(seconds=s) for s in ours.nav["time_s"]])
        assert np.abs((ds["time_s"].values - times.astype("datetime64[ns]")) / np.timedelta64(1, "us")).max() <= 1
        np.testing.assert_allclose(ds["slant_range_m"].values, (np.arange(bins) + 0.5) * 0.1)
        units = {name: ds[name].attrs.get("units") for name in ds.coords if name not in ("spatial_ref", "time_s")}
        assert units == {"ping": "1", "slant_range_m": "m", "along_m": "m", "x_m": "m", "y_m": "m", "altitude_m": "m",
                         "heading_rad": "rad", "roll_rad": "rad", "pitch_rad": "rad", "lat_deg": "degrees_north",
                         "lon_deg": "degrees_east", "easting_m": "m", "northing_m": "m"}
        assert ds["time_s"].encoding["units"] == "seconds since 2026-01-01 00:00:00"
        assert ds["port"].attrs["units"] == "1" and ds["port"].attrs["grid_mapping"] == "spatial_ref"
        assert ds["labels_port"].attrs["flag_meanings"].split() == ["seabed", "target_highlight", "shadow", "no_data"]
        assert ds["spatial_ref"].attrs["epsg_code"] == "EPSG:32756"


def test_targets_and_root_open_in_xarray_with_the_crs(store):
    """The targets' group opens with its positions (local, geodetic, UTM) as coordinates along
    ``target`` equal to ``read_targets``; the root carries the origin, the EPSG code and WKT."""
    pyproj = pytest.importorskip("pyproj")
    path, spec = store
    ours = read_targets(open_survey(path))
    ds = xr.open_zarr(path, group="targets")
    assert dict(ds.sizes) == {"target": 2, "axis": 3}
    assert {"x_m", "y_m", "z_m", "lat_deg", "lon_deg", "easting_m", "northing_m"} <= set(ds.coords)
    for name, values in ours.items():
        np.testing.assert_array_equal(ds[name].values, values)
    assert ds["class_index"].attrs["flag_meanings"].split() == list(CLASS_NAMES)
    root = xr.open_zarr(path)
    assert root.attrs["crs_epsg"] == 32756 and root.attrs["format_version"] == 2
    assert (root.attrs["origin_lat_deg"], root.attrs["origin_lon_deg"]) == ORIGIN
    assert pyproj.CRS.from_wkt(root.attrs["crs_wkt"]).to_epsg() == 32756
    # the UTM positions are the latitude/longitude projected by an independent transformer
    to_utm = pyproj.Transformer.from_crs(4326, 32756, always_xy=True)
    easting, northing = to_utm.transform(ds["lon_deg"].values, ds["lat_deg"].values)
    assert np.abs(easting - ds["easting_m"].values).max() < 1e-3
    assert np.abs(northing - ds["northing_m"].values).max() < 1e-3


def test_geodetic_navigation_follows_the_local_track(store):
    """Along a line the UTM track has the local track's length (within UTM's scale error) and
    direction (the line's, turned by the meridian convergence PROJ gives at the origin), and
    starts where the line does."""
    pyproj = pytest.importorskip("pyproj")
    path, spec = store
    line = read_line(open_survey(path), 0)
    local = np.hypot(np.diff(line.nav["x_m"]), np.diff(line.nav["y_m"])).sum()
    utm = np.hypot(np.diff(line.nav["easting_m"]), np.diff(line.nav["northing_m"])).sum()
    assert abs(utm / local - 1.0) < 1e-3  # UTM's scale factor within its 0.1 % bound
    bearing = np.arctan2(line.nav["northing_m"][-1] - line.nav["northing_m"][0],
                         line.nav["easting_m"][-1] - line.nav["easting_m"][0])
    convergence_rad = np.radians(pyproj.Proj("EPSG:32756").get_factors(ORIGIN[1], ORIGIN[0]).meridian_convergence)
    assert abs(convergence_rad) > 0.01  # 1.75 degrees west of the central meridian: the test can tell
    assert abs(bearing - (np.pi / 4 + convergence_rad)) < 1e-4
    x0, y0 = spec.geo_frame().local(line.nav["lon_deg"][0], line.nav["lat_deg"][0])
    assert abs(float(x0) - 30.0) < 1e-6 and abs(float(y0) - 30.0) < 1e-6


def test_format_version_1_store_is_refused_with_the_fix(store, tmp_path):
    """A store of the previous layout (no format_version) is refused with one line that says to
    render it again, not misread."""
    import shutil

    old = tmp_path / "old.zarr"
    shutil.copytree(store[0], old)
    meta = json.loads((old / "zarr.json").read_text())
    del meta["attributes"]["format_version"]
    meta.pop("consolidated_metadata", None)
    (old / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="format version 1.*render the survey again"):
        open_survey(old)
