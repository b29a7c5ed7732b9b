"""Survey frame on the Earth (sonarsim.world.geodesy): the local frame, latitude/longitude and UTM."""

import math

import numpy as np
import pytest

from sonarsim.core.errors import ConfigError
from sonarsim.world.geodesy import DEFAULT_ORIGIN_LAT_DEG, DEFAULT_ORIGIN_LON_DEG, GeoFrame, utm_epsg, utm_zone

pyproj = pytest.importorskip("pyproj")
GEOD = pyproj.Geod(ellps="WGS84")  # Karney's geodesics (GeographicLib): an independent reference


@pytest.mark.parametrize("lat_deg, lon_deg", [
    pytest.param(DEFAULT_ORIGIN_LAT_DEG, DEFAULT_ORIGIN_LON_DEG, id="default-buzzards-bay"),
    pytest.param(-33.85, 151.25, id="sydney-south"),
    pytest.param(69.0, 18.9, id="tromso-high-latitude"),
])
def test_local_frame_is_metres_east_and_north_of_the_origin(lat_deg, lon_deg):
    """A point (x, y) lies hypot(x, y) metres from the origin at the bearing atan2(x, y) clockwise
    from true north, on the WGS 84 ellipsoid, within 1 mm over a survey's extent; the origin is
    (0, 0); lonlat and local are inverses."""
    frame = GeoFrame(lat_deg, lon_deg)
    x = np.array([0.0, 0.0, 1000.0, -600.0, 1200.0, -35.5])
    y = np.array([0.0, 1000.0, 0.0, 800.0, -1200.0, 0.25])
    lon, lat = frame.lonlat(x, y)
    assert lon[0] == pytest.approx(lon_deg, abs=1e-12) and lat[0] == pytest.approx(lat_deg, abs=1e-12)
    azimuth, _, distance = GEOD.inv(np.full(5, lon_deg), np.full(5, lat_deg), lon[1:], lat[1:])
    assert np.abs(distance - np.hypot(x[1:], y[1:])).max() < 1e-3
    expected_az = np.degrees(np.arctan2(x[1:], y[1:]))
    assert np.abs((azimuth - expected_az + 180.0) % 360.0 - 180.0).max() * math.pi / 180 * 1000.0 < 1e-3  # < 1 mm at 1 km
    back_x, back_y = frame.local(lon, lat)
    assert np.abs(back_x - x).max() < 1e-6 and np.abs(back_y - y).max() < 1e-6


@pytest.mark.parametrize("lat_deg", [pytest.param(41.55, id="north"), pytest.param(-12.5, id="south"),
                                     pytest.param(0.0, id="equator")])
def test_utm_on_the_central_meridian_is_the_scaled_meridian_arc(lat_deg):
    """On a zone's central meridian, UTM easting is 500 km exactly and northing is 0.9996 times
    the meridian arc from the equator (plus 10,000 km south of it), to < 1 mm; the zone and EPSG
    code are those of the point."""
    central_lon = -69.0  # zone 19
    frame = GeoFrame(lat_deg, central_lon)
    easting, northing = frame.utm(0.0, 0.0)
    _, _, arc = GEOD.inv(central_lon, 0.0, central_lon, lat_deg)
    expected_northing = 0.9996 * arc if lat_deg >= 0 else 10_000_000.0 - 0.9996 * arc
    assert abs(float(easting) - 500_000.0) < 1e-3
    assert abs(float(northing) - expected_northing) < 1e-3
    assert frame.epsg == (32619 if lat_deg >= 0 else 32719)


def test_utm_zone_and_epsg_of_known_places():
    """Zones and EPSG codes of places whose zones are known (standard 6-degree zones)."""
    assert utm_zone(-70.8) == 19 and utm_epsg(41.55, -70.8) == 32619  # Buzzards Bay
    assert utm_zone(151.25) == 56 and utm_epsg(-33.85, 151.25) == 32756  # Sydney
    assert utm_zone(-180.0) == 1 and utm_zone(179.99) == 60 and utm_zone(0.0) == 31 and utm_zone(-0.01) == 30


def test_crs_attributes_name_the_zone():
    """The CF grid mapping is transverse Mercator of the zone; the WKT and EPSG say the same."""
    frame = GeoFrame()
    attrs = frame.grid_mapping_attrs()
    assert attrs["grid_mapping_name"] == "transverse_mercator"
    assert attrs["longitude_of_central_meridian"] == -69.0 and attrs["scale_factor_at_central_meridian"] == 0.9996
    assert attrs["epsg_code"] == "EPSG:32619" and "UTM zone 19N" in attrs["crs_wkt"]
    assert pyproj.CRS.from_wkt(frame.attrs()["crs_wkt"]).to_epsg() == 32619


@pytest.mark.parametrize("lat, lon, field", [
    pytest.param(85.0, 0.0, "origin_lat_deg", id="north-of-utm"),
    pytest.param(float("nan"), 0.0, "origin_lat_deg", id="nan"),
    pytest.param(10.0, 200.0, "origin_lon_deg", id="longitude-out-of-range"),
])
def test_bad_origin_is_refused_naming_the_field(lat, lon, field):
    """An origin UTM does not cover, or not a number, raises ConfigError naming the field."""
    with pytest.raises(ConfigError, match=field):
        GeoFrame(lat, lon)
