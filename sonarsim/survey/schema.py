"""Names, dimensions and CF-style attributes of every array of a survey store (``swath_store``).

One place says what each array is called, which dimensions it spans and what its attributes
are, so that the writer and the readers agree and ``xarray.open_zarr`` sees each group as a
dataset: images on ``(ping, slant_range_m)``, navigation and geodetic positions as coordinates
along ``ping``, the targets along ``target``, and the UTM CRS as a ``spatial_ref`` grid-mapping
variable (CF conventions 1.10: ``units``, ``standard_name``, ``long_name``, ``coordinates``,
``grid_mapping``, ``flag_values``/``flag_meanings``).
"""

from __future__ import annotations

import numpy as np

from sonarsim.survey.spec import EPOCH

FORMAT = "sonarsim-swath"
FORMAT_VERSION = 2
"""Version of the store layout: 2 puts every array in its dataset's group with dimension names;
1 (navigation in a ``nav/`` subgroup, no geodetic coordinates) is no longer read."""
SIDES = ("port", "starboard")
PING_DIM, RANGE_DIM, TARGET_DIM, AXIS_DIM = "ping", "slant_range_m", "target", "axis"
NAV_FIELDS = ("time_s", "x_m", "y_m", "heading_rad", "altitude_m", "roll_rad", "pitch_rad", "along_m")
"""Navigation per ping, float64 [ping] (``swath.LineNavigation``)."""
GEO_FIELDS = ("lat_deg", "lon_deg", "easting_m", "northing_m")
"""Geodetic position per ping (or target), float64, from ``geodesy.GeoFrame``."""
GRID_MAPPING = "spatial_ref"
LABEL_MEANINGS = "seabed target_highlight shadow no_data"
"""Flag meanings of the label values 0, 1, 2, 3."""

_TIME_UNITS = f"seconds since {EPOCH:%Y-%m-%d %H:%M:%S}"
_POSITION_ATTRS = {
    "x_m": {"units": "m", "long_name": "east of the survey origin (local azimuthal equidistant frame)"},
    "y_m": {"units": "m", "long_name": "north of the survey origin (local azimuthal equidistant frame)"},
    "lat_deg": {"units": "degrees_north", "standard_name": "latitude", "long_name": "latitude (WGS 84)"},
    "lon_deg": {"units": "degrees_east", "standard_name": "longitude", "long_name": "longitude (WGS 84)"},
    "easting_m": {"units": "m", "standard_name": "projection_x_coordinate", "long_name": "UTM easting",
                  "grid_mapping": GRID_MAPPING},
    "northing_m": {"units": "m", "standard_name": "projection_y_coordinate", "long_name": "UTM northing",
                   "grid_mapping": GRID_MAPPING},
}
_NAV_ATTRS = {
    "ping": {"units": "1", "long_name": "ping number within the line (XTF PingNumber)"},
    "time_s": {"units": _TIME_UNITS, "calendar": "proleptic_gregorian", "standard_name": "time",
               "long_name": "ping time (UTC)"},
    "along_m": {"units": "m", "long_name": "distance from the line's start along its heading"},
    "heading_rad": {"units": "rad", "long_name": "vehicle heading, counter-clockwise from east (x)"},
    "altitude_m": {"units": "m", "long_name": "height of the sonar over the seabed's reference plane z = 0"},
    "roll_rad": {"units": "rad", "long_name": "roll, starboard down positive"},
    "pitch_rad": {"units": "rad", "long_name": "pitch, nose up positive"},
    **_POSITION_ATTRS,
}
LINE_COORDS = ("ping", *NAV_FIELDS, *GEO_FIELDS, RANGE_DIM, GRID_MAPPING)
"""Every coordinate of a line's dataset (listed in its images' ``coordinates`` attribute)."""
TARGET_COORDS = ("x_m", "y_m", "z_m", *GEO_FIELDS, GRID_MAPPING)
_TARGET_ATTRS = {
    "class_index": {"units": "1", "long_name": "target class"},
    "z_m": {"units": "m", "long_name": "seabed height under the target's centre"},
    "yaw_rad": {"units": "rad", "long_name": "yaw, counter-clockwise from east"},
    "tilt_rad": {"units": "rad", "long_name": "tilt from resting on the seabed"},
    "burial_m": {"units": "m", "long_name": "burial depth"},
    "volume_m3": {"units": "m3", "long_name": "volume"},
    "mu": {"units": "1", "long_name": "backscatter strength (Lambert mu)"},
    "dims_m": {"units": "m", "long_name": "class dimensions (NaN-padded)"},
    **_POSITION_ATTRS,
}


def image_attrs(side: str, *, labels: bool) -> dict:
    """Attributes of a line's waterfall (``labels`` False) or label image of ``side``."""
    common = {"coordinates": " ".join(c for c in LINE_COORDS if c != RANGE_DIM), "grid_mapping": GRID_MAPPING}
    if labels:
        return {"long_name": f"{side} label per bin", "flag_values": [0, 1, 2, 3], "flag_meanings": LABEL_MEANINGS,
                **common}
    return {"units": "1", "long_name": f"{side} backscatter intensity, linear (TVG applied)",
            "comment": "bin b covers slant range [b, b + 1) * bin_size_m; bin 0 at the sonar", **common}


def line_arrays(nav: dict[str, np.ndarray], geo: dict[str, np.ndarray], bin_count: int,
                bin_size_m: float) -> dict[str, tuple[np.ndarray, tuple[str, ...], dict]]:
    """A line's coordinate arrays: name -> (values, dimension names, attributes).

    Args:
        nav: NAV_FIELDS -> float64 [ping].
        geo: GEO_FIELDS -> float64 [ping].
        bin_count, bin_size_m: the slant-range bins (centres at ``(b + 0.5) * bin_size_m``) [m].
    """
    count = len(nav["time_s"])
    out = {"ping": (np.arange(count, dtype=np.int64), (PING_DIM,), _NAV_ATTRS["ping"])}
    for name in (*NAV_FIELDS, *GEO_FIELDS):
        values = nav[name] if name in nav else geo[name]
        out[name] = (np.asarray(values, np.float64), (PING_DIM,), _NAV_ATTRS[name])
    out[RANGE_DIM] = ((np.arange(bin_count, dtype=np.float64) + 0.5) * bin_size_m, (RANGE_DIM,),
                      {"units": "m", "long_name": "slant range of the bin centre",
                       "comment": "bin b covers slant range [b, b + 1) * bin_size_m"})
    return out


def targets_arrays(arrays: dict[str, np.ndarray], class_names) -> dict[str, tuple[np.ndarray, tuple[str, ...], dict]]:
    """The targets' arrays: name -> (values, dimension names, attributes); ``arrays`` holds
    float64 [target] (``dims_m`` [target, 3], ``class_index`` int8)."""
    coordinates = " ".join(TARGET_COORDS)
    out = {}
    for name, values in arrays.items():
        attrs = dict(_TARGET_ATTRS[name] if name in _TARGET_ATTRS else _POSITION_ATTRS[name])
        if name not in TARGET_COORDS:
            attrs["coordinates"] = coordinates
        if name == "class_index":
            attrs.update(flag_values=list(range(len(class_names))), flag_meanings=" ".join(class_names))
        out[name] = (values, (TARGET_DIM, AXIS_DIM) if np.ndim(values) == 2 else (TARGET_DIM,), attrs)
    return out


def store_attrs(frame) -> dict:
    """Root attributes of the layout and the CRS (``geodesy.GeoFrame.attrs``), plus the CF ones."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "Conventions": "CF-1.10", **frame.attrs()}
