"""Where a survey is on the Earth: the local frame's origin, latitude/longitude and UTM.

The simulator's world frame is metres east (x) and north (y) of an origin given as a WGS 84
latitude and longitude (``SurveySpec.origin_lat_deg``, ``origin_lon_deg``). The frame is the
azimuthal equidistant projection centred on the origin (PROJ ``aeqd`` on the WGS 84 ellipsoid,
no false easting or northing): distances and azimuths from the origin are true on the ellipsoid,
so a point at (x, y) lies ``hypot(x, y)`` metres from the origin at the bearing
``atan2(x, y)`` clockwise from true north. Headings in the frame are therefore true headings at
the origin; over a survey of a few kilometres they differ from true headings by far less than
the vehicle's own wander.

Every position is also given as WGS 84 latitude/longitude (EPSG:4326) and as UTM easting and
northing in the zone of the origin (EPSG:326zz north of the equator, 327zz south of it; the
standard 6-degree zones, without the Norway and Svalbard exceptions), so that a survey's lines
stay in one zone even where they cross a zone boundary. The projections are PROJ's (``pyproj``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from sonarsim.core.errors import ConfigError

DEFAULT_ORIGIN_LAT_DEG = 41.55
"""Default origin latitude [deg north]: open water in Buzzards Bay, Massachusetts (UTM zone 19N)."""
DEFAULT_ORIGIN_LON_DEG = -70.80
"""Default origin longitude [deg east] (negative: west of Greenwich)."""
GEOGRAPHIC_EPSG = 4326
"""WGS 84 latitude/longitude."""
UTM_LATITUDE_RANGE_DEG = (-80.0, 84.0)
"""Latitudes UTM covers [deg]; an origin outside is refused."""


def check_origin(lat_deg, lon_deg, *, what: str = "origin") -> tuple[float, float]:
    """(lat, lon) as floats after checking UTM covers them; raises ConfigError naming ``what``."""
    for name, value in (("lat_deg", lat_deg), ("lon_deg", lon_deg)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{what}_{name} must be a finite number of degrees (got {value!r})")
    lo, hi = UTM_LATITUDE_RANGE_DEG
    if not lo <= lat_deg <= hi:
        raise ConfigError(f"{what}_lat_deg must be within [{lo:g}, {hi:g}] (UTM's latitudes; got {lat_deg:g})")
    if not -180.0 <= lon_deg <= 180.0:
        raise ConfigError(f"{what}_lon_deg must be within [-180, 180] (got {lon_deg:g})")
    return float(lat_deg), float(lon_deg)


def utm_zone(lon_deg: float) -> int:
    """Standard UTM zone (1 to 60) of a longitude [deg]."""
    return int(math.floor((float(lon_deg) + 180.0) / 6.0)) % 60 + 1


def utm_epsg(lat_deg: float, lon_deg: float) -> int:
    """EPSG code of the WGS 84 UTM zone of a point: 32600 + zone north of the equator, 32700 + zone south."""
    return (32600 if lat_deg >= 0.0 else 32700) + utm_zone(lon_deg)


@dataclass(frozen=True)
class GeoFrame:
    """The survey's local frame (x east, y north [m] of the origin) and its geodetic coordinates."""

    origin_lat_deg: float = DEFAULT_ORIGIN_LAT_DEG
    """Latitude of the local frame's origin (x = y = 0) [deg north, WGS 84]."""
    origin_lon_deg: float = DEFAULT_ORIGIN_LON_DEG
    """Longitude of the origin [deg east, WGS 84]."""

    def __post_init__(self) -> None:
        lat, lon = check_origin(self.origin_lat_deg, self.origin_lon_deg)
        object.__setattr__(self, "origin_lat_deg", lat)
        object.__setattr__(self, "origin_lon_deg", lon)

    @property
    def epsg(self) -> int:
        """EPSG code of the UTM zone of the origin (every easting/northing of the survey is in it)."""
        return utm_epsg(self.origin_lat_deg, self.origin_lon_deg)

    @property
    def local_proj(self) -> str:
        """PROJ string of the local frame."""
        return (f"+proj=aeqd +lat_0={self.origin_lat_deg!r} +lon_0={self.origin_lon_deg!r} +x_0=0 +y_0=0 "
                "+ellps=WGS84 +units=m +no_defs")

    @functools.cached_property
    def _to_lonlat(self):
        return _transformer(self.local_proj, f"EPSG:{GEOGRAPHIC_EPSG}")

    @functools.cached_property
    def _to_utm(self):
        return _transformer(self.local_proj, f"EPSG:{self.epsg}")

    @functools.cached_property
    def _from_lonlat(self):
        return _transformer(f"EPSG:{GEOGRAPHIC_EPSG}", self.local_proj)

    def lonlat(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """Longitude and latitude [deg, WGS 84] of local points (x, y) [m]; arrays of any one shape."""
        lon, lat = self._to_lonlat.transform(
            np.asarray(x_m, np.float64), np.asarray(y_m, np.float64))
        return np.asarray(lon, np.float64), np.asarray(lat, np.float64)

    def utm(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """UTM easting and northing [m] (zone of the origin, ``epsg``) of local points (x, y) [m]."""
        e, n = self._to_utm.transform(
            np.asarray(x_m, np.float64), np.asarray(y_m, np.float64))
        return np.asarray(e, np.float64), np.asarray(n, np.float64)

    def local(self, lon_deg, lat_deg) -> tuple[np.ndarray, np.ndarray]:
        """Local (x, y) [m] of WGS 84 points (the inverse of ``lonlat``)."""
        x, y = self._from_lonlat.transform(
            np.asarray(lon_deg, np.float64), np.asarray(lat_deg, np.float64))
        return np.asarray(x, np.float64), np.asarray(y, np.float64)

    def utm_wkt(self) -> str:
        """WKT2 of the UTM CRS."""
        return _crs(f"EPSG:{self.epsg}").to_wkt()

    def grid_mapping_attrs(self) -> dict:
        """CF grid-mapping attributes of the UTM CRS (``grid_mapping_name``, its parameters,
        ``crs_wkt``), plus ``spatial_ref`` (the same WKT, as GDAL reads it) and ``epsg_code``."""
        attrs = {key: (value.item() if hasattr(value, "item") else value)
                 for key, value in _crs(f"EPSG:{self.epsg}").to_cf().items()}
        attrs["spatial_ref"] = attrs["crs_wkt"]
        attrs["epsg_code"] = f"EPSG:{self.epsg}"
        return attrs

    def attrs(self) -> dict:
        """What a store records of the frame: origin, EPSG codes, WKT of the UTM CRS, PROJ of the local frame."""
        return {"origin_lat_deg": self.origin_lat_deg, "origin_lon_deg": self.origin_lon_deg,
                "crs_epsg": self.epsg, "crs_wkt": self.utm_wkt(), "geographic_crs_epsg": GEOGRAPHIC_EPSG,
                "local_crs_proj": self.local_proj}


def _crs(definition: str):
    import pyproj

    return pyproj.CRS.from_user_input(definition)


def _transformer(source: str, target: str):
    import pyproj

    return pyproj.Transformer.from_crs(_crs(source), _crs(target), always_xy=True)
