"""Real recordings into a survey store of the layout ``swath_store`` writes (``docs/real-data.md``).

An imported line is a recorded one: its waterfalls are the recording's samples as recorded (with
the instrument's own gain and TVG, stated in the store's ``source`` attribute), its navigation the
recorded positions, headings, depths and times. The store carries a ``SwathConfig`` of the
recording (range, bin size, median altitude and speed, no motion) and a one-line survey plan from
the first to the last ping in a local frame whose origin is the first ping's position, so every
tool that reads a survey store (waterfall PNG and figure, mosaic, ``realism``) reads it too.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core.atomic import written_together
from sonarsim.dataset.zarr_v3 import open_v3_group
from sonarsim.core.errors import DatasetError
from sonarsim.world.geodesy import GeoFrame
from sonarsim.survey.spec import SurveyLine, SurveySpec, SwathConfig, VehicleMotion, spec_to_dict
from sonarsim.survey.schema import (
    GEO_FIELDS, NAV_FIELDS, PING_DIM, RANGE_DIM, SIDES, image_attrs, line_arrays, store_attrs,
)
from sonarsim.survey.store import _consolidate, _write_array, _write_grid_mapping, check_store_path
from sonarsim.world.targets import CLASS_NAMES

LABEL_SEABED, LABEL_NO_DATA = 0, 3


@dataclass
class ImportedLine:
    """One recorded line, ready for the store."""

    port: np.ndarray
    """float32 [ping, bin]: samples as recorded, bin 0 at the transducer."""
    starboard: np.ndarray
    valid_bins: np.ndarray
    """int64 [ping]: bins each ping recorded (the rest are padding, labelled no data)."""
    lon_deg: np.ndarray
    """float64 [ping], WGS 84."""
    lat_deg: np.ndarray
    time_s: np.ndarray
    """float64 [ping], seconds since ``swath.EPOCH`` (UTC)."""
    heading_rad: np.ndarray
    """float64 [ping], counter-clockwise from east."""
    altitude_m: np.ndarray
    """float64 [ping], height of the transducer over the seabed."""
    speed_mps: np.ndarray
    """float64 [ping]: along-track distance integrates it over the ping times."""
    roll_rad: np.ndarray | None = None
    pitch_rad: np.ndarray | None = None


def _labels(line: ImportedLine, bin_size_m: float) -> np.ndarray:
    """uint8 [ping, bin]: no data in the water column (slant range below the altitude) and past
    each ping's recorded samples; seabed (unclassified) elsewhere."""
    pings, bins = line.port.shape
    centre_m = (np.arange(bins) + 0.5) * bin_size_m
    labels = np.full((pings, bins), LABEL_SEABED, np.uint8)
    labels[centre_m[None, :] < line.altitude_m[:, None]] = LABEL_NO_DATA
    labels[np.arange(bins)[None, :] >= line.valid_bins[:, None]] = LABEL_NO_DATA
    return labels


def line_navigation_arrays(line: ImportedLine, frame: GeoFrame) -> tuple[dict, dict]:
    """(NAV_FIELDS, GEO_FIELDS) -> float64 [ping] of a recorded line in ``frame``."""
    x, y = frame.local(line.lon_deg, line.lat_deg)
    dt = np.diff(line.time_s, prepend=line.time_s[:1])
    zeros = np.zeros(len(x))
    nav = {"time_s": line.time_s, "x_m": x, "y_m": y, "heading_rad": line.heading_rad,
           "altitude_m": line.altitude_m, "roll_rad": zeros if line.roll_rad is None else line.roll_rad,
           "pitch_rad": zeros if line.pitch_rad is None else line.pitch_rad,
           "along_m": np.cumsum(line.speed_mps * dt)}
    easting, northing = frame.utm(x, y)
    geo = {"lat_deg": np.asarray(line.lat_deg, np.float64), "lon_deg": np.asarray(line.lon_deg, np.float64),
           "easting_m": easting, "northing_m": northing}
    return {k: np.asarray(nav[k], np.float64) for k in NAV_FIELDS}, {k: geo[k] for k in GEO_FIELDS}


def recording_config(lines: list[ImportedLine], bin_size_m: float) -> SwathConfig:
    """The ``SwathConfig`` that describes the recording: its range (bins x bin size), its median
    altitude and speed, no vehicle motion."""
    bins = max(line.port.shape[1] for line in lines)
    altitude = float(np.median(np.concatenate([line.altitude_m for line in lines])))
    speed = float(np.median(np.concatenate([line.speed_mps for line in lines])))
    return SwathConfig(range_m=bins * bin_size_m, altitude_m=altitude, speed_mps=max(speed, 1e-3),
                       bin_size_m=bin_size_m, motion=VehicleMotion.still())


def _survey(lines: list[ImportedLine], frame: GeoFrame, navs: list[dict]) -> SurveySpec:
    survey_lines, xs, ys = [], [], []
    for nav in navs:
        x, y = nav["x_m"], nav["y_m"]
        end = (x[-1], y[-1]) if np.hypot(x[-1] - x[0], y[-1] - y[0]) > 0 else (x[0] + 1e-3, y[0])
        survey_lines.append(SurveyLine((x[0], y[0]), end))
        xs += [x.min(), x.max(), end[0]]
        ys += [y.min(), y.max(), end[1]]
    margin = 10.0
    region = (min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin)
    return SurveySpec(lines=tuple(survey_lines), region_m=region, origin_lat_deg=frame.origin_lat_deg,
                      origin_lon_deg=frame.origin_lon_deg)


def write_imported_survey(out: str | os.PathLike, lines: list[ImportedLine], *, bin_size_m: float, source: dict,
                          provenance: dict | None = None) -> Path:
    """A new survey store at ``out`` holding ``lines`` (module docstring); returns its path.

    Args:
        out: the store's directory; must not exist.
        lines: the recorded lines (at least one, each with at least two pings).
        bin_size_m: slant range per sample [m].
        source: what was read and how (the format, the file, the sample units, the instrument's
            processing); stored as the root attribute ``source``.
        provenance: ``provenance.provenance_record(...)`` (default: made here).
    """
    from sonarsim.core.provenance import provenance_record

    if not lines or any(len(line.time_s) < 2 for line in lines):
        raise DatasetError("a recording needs at least one line of two pings or more to import")
    out = check_store_path(out)
    frame = GeoFrame(float(lines[0].lat_deg[0]), float(lines[0].lon_deg[0]))
    navs = [line_navigation_arrays(line, frame) for line in lines]
    config = recording_config(lines, bin_size_m)
    spec = _survey(lines, frame, [nav for nav, _ in navs])
    with written_together(out) as (tmp,):
        group = open_v3_group(tmp, mode="w")
        group.attrs.update({
            **store_attrs(frame), "version": __version__, "config": config.to_dict(), "survey": spec_to_dict(spec),
            "source": source, "units": f"intensity {source.get('sample_units', 'as recorded')}; lengths m; "
                                       "angles rad; time s",
            "comment": "an imported recording: x east, y north of the first ping [m]; heading counter-clockwise "
                       "from +x; bin b covers slant range [b, b + 1) * bin_size_m; port is left of the heading",
            "complete": False, **(provenance or provenance_record(device="cpu", argv=sys.argv))})
        targets = group.create_group("targets", attributes={"class_names": list(CLASS_NAMES)})
        _write_grid_mapping(targets, frame)
        for index, (line, (nav, geo)) in enumerate(zip(lines, navs)):
            _write_line(group, index, line, nav, geo, spec.lines[index], frame, bin_size_m, source)
        group.attrs["complete"] = True
        _consolidate(tmp)
    return out


def _write_line(group, index, line: ImportedLine, nav, geo, survey_line, frame, bin_size_m, source) -> None:
    pings, bins = line.port.shape
    g = group.create_group(f"line_{index:03d}", attributes={
        "start_xy_m": list(survey_line.start_xy_m), "end_xy_m": list(survey_line.end_xy_m),
        "heading_rad": survey_line.heading_rad, "ping_count": pings})
    for name, (values, dims, attrs) in line_arrays(nav, geo, bins, bin_size_m).items():
        _write_array(g, name, values, dims, attrs)
    _write_grid_mapping(g, frame)
    labels = _labels(line, bin_size_m)
    for side, image in zip(SIDES, (line.port, line.starboard)):
        attrs = {**image_attrs(side, labels=False), "units": "1",
                 "long_name": f"{side} backscatter as recorded ({source.get('sample_units', 'as recorded')})"}
        _write_array(g, side, np.asarray(image, np.float32), (PING_DIM, RANGE_DIM), attrs)
        _write_array(g, f"labels_{side}", labels, (PING_DIM, RANGE_DIM), image_attrs(side, labels=True))
