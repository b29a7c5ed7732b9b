"""Survey stores: every line's waterfalls, labels and navigation, and the targets, in one Zarr v3 group.

Layout of ``SURVEY.zarr`` (format version 2; ``zarr`` or ``xarray.open_zarr(store, group=...)``
open it without our code: every array names its dimensions, every group is one CF-style dataset
whose coordinates are listed in its variables' ``coordinates`` attribute; ``docs/formats.md``)::

    attrs            format "sonarsim-swath", format_version 2, config (SwathConfig), survey (plan JSON
                     with targets), provenance (commit, dirty, device, date_utc, argv, versions),
                     origin_lat_deg, origin_lon_deg, crs_epsg (UTM zone of the origin), crs_wkt,
                     geographic_crs_epsg 4326, local_crs_proj, Conventions, comment
    line_000/        attrs: start_xy_m, end_xy_m, heading_rad, ping_count
      port           [ping, slant_range_m]  linear intensity (float16 or float32), bin 0 at the sonar
      starboard      [ping, slant_range_m]
      labels_port    [ping, slant_range_m]  uint8: 0 seabed, 1 target highlight, 2 shadow, 3 no data
      labels_starboard
      ping           [ping] int64 ping number; slant_range_m [slant_range_m] bin centres [m]
      time_s, along_m, x_m, y_m, heading_rad, altitude_m, roll_rad, pitch_rad,
      lat_deg, lon_deg, easting_m, northing_m                                  float64 [ping]
      spatial_ref    [] the UTM CRS as CF grid-mapping attributes (crs_wkt, spatial_ref, epsg_code)
    targets/         class_index int8, x_m, y_m, z_m, yaw_rad, tilt_rad, burial_m, volume_m3, mu,
                     lat_deg, lon_deg, easting_m, northing_m float64 [target]; dims_m float64
                     [target, axis] (NaN-padded); spatial_ref; attrs: class_names

The store is written in a locked staging folder beside ``--out`` and renamed when complete
(``sonarsim.core.atomic.written_together``), so an interrupted run leaves no partial store under that
name, and the staging a killed run leaves is removed by the next run for that name. Stores of
format version 1 (navigation in a ``nav/`` subgroup, no geodetic coordinates) are refused with a
request to render again.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core.atomic import atomic_write_bytes, check_name_lengths, written_together
from sonarsim.dataset.zarr_v3 import open_v3_group
from sonarsim.core.errors import ConfigError, DatasetError, OutputError
from sonarsim.core.storable import unstorable_value
from sonarsim.oid.palette import to_display
from sonarsim.survey.spec import SurveySpec, SwathConfig, line_navigation, spec_to_dict
from sonarsim.survey.schema import (
    FORMAT, FORMAT_VERSION, GEO_FIELDS, GRID_MAPPING, NAV_FIELDS, PING_DIM, RANGE_DIM, SIDES, image_attrs,
    line_arrays, store_attrs, targets_arrays,
)
from sonarsim.world.targets import CLASS_NAMES

STORE_DTYPES = ("float16", "float32")
SLAB_BLOCKS = 16
"""Blocks of a line gathered on the host and written in one assignment per array, by a thread, while the
next ones render (host memory: two slabs)."""
STAGING_NAME_BYTES = 0
"""What staging adds to the store's name: nothing (``sonarsim.core.atomic.staging_folder`` stages it under
its own name, inside a folder whose name keeps at most 96 characters of it)."""


def check_store_path(path: str | os.PathLike, what: str = "--out") -> Path:
    """Refuse, before any work, a store path that exists, whose folder cannot be written, or whose
    name (with the 10 bytes of its staging folder's, ``.NAME.XXXXXXXX``) is too long."""
    out = check_name_lengths(path, what=what, staging_bytes=STAGING_NAME_BYTES)
    if out.exists():
        raise OutputError(f"{what} {out} already exists: remove it or choose another path")
    folder = out.parent if str(out.parent) else Path(".")
    while not folder.exists() and folder.parent != folder:
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {out}: folder {folder} is not a writable folder")
    return out


@dataclass
class SurveySummary:
    """What ``render_survey`` did."""

    path: Path
    lines: int
    pings: int
    wall_s: float
    render_s: float
    rays: int

    def format(self) -> str:
        return (f"{self.path}: {self.lines} line(s), {self.pings} pings in {self.wall_s:.1f} s "
                f"({self.pings / max(self.wall_s, 1e-9):.0f} pings/s, {self.rays / 1e6:.1f} M rays)")


def _geodetic(frame, x_m, y_m) -> dict[str, np.ndarray]:
    """GEO_FIELDS of local points (float64 arrays of one shape)."""
    lon, lat = frame.lonlat(x_m, y_m)
    easting, northing = frame.utm(x_m, y_m)
    return {"lat_deg": lat, "lon_deg": lon, "easting_m": easting, "northing_m": northing}


def _targets_arrays(spec: SurveySpec, renderer) -> dict[str, np.ndarray]:
    targets = spec.targets
    n = len(targets)
    dims = np.full((n, 3), np.nan)
    for i, t in enumerate(targets):
        dims[i, : len(t.target.dims_m)] = t.target.dims_m
    ground = renderer.seabed_heights(np.array([[t.x_m, t.y_m] for t in targets]).reshape(-1, 2)).astype(np.float64)
    x = np.array([t.x_m for t in targets], np.float64)
    y = np.array([t.y_m for t in targets], np.float64)
    return {
        "class_index": np.array([CLASS_NAMES.index(t.target.class_name) for t in targets], np.int8),
        "x_m": x,
        "y_m": y,
        "z_m": ground,
        "yaw_rad": np.array([t.target.yaw_rad for t in targets], np.float64),
        "tilt_rad": np.array([t.target.tilt_rad for t in targets], np.float64),
        "burial_m": np.array([t.target.burial_m for t in targets], np.float64),
        "volume_m3": np.array([t.target.volume_m3 for t in targets], np.float64),
        "mu": np.array([t.mu for t in targets], np.float64),
        "dims_m": dims,
        **_geodetic(spec.geo_frame(), x, y),
    }


def _write_array(group, name: str, values: np.ndarray, dims: tuple[str, ...], attrs: dict) -> None:
    """One whole array, with its dimension names and attributes."""
    from zarr.codecs import ZstdCodec

    values = np.asarray(values)
    shape = values.shape if values.size or values.ndim == 0 else (0,) + values.shape[1:]
    chunk_shape = tuple(max(1, s) for s in shape)
    array = group.create_array(name=name, shape=shape, dtype=values.dtype, chunks=chunk_shape,
                               compressors=ZstdCodec(level=1), fill_value=0, dimension_names=dims,
                               attributes=attrs)
    if values.size:
        array[...] = values


def _write_grid_mapping(group, frame) -> None:
    """The scalar ``spatial_ref`` variable whose attributes describe the UTM CRS."""
    _write_array(group, GRID_MAPPING, np.array(0, np.int32), (), frame.grid_mapping_attrs())


def render_survey(
    spec: SurveySpec,
    config: SwathConfig,
    out: str | os.PathLike,
    *,
    device=None,
    dtype: str = "float16",
    provenance: dict | None = None,
    progress: bool = False,
    renderer=None,
) -> SurveySummary:
    """Render every line of a survey into a new Zarr store at ``out`` (layout in the module docstring).

    Args:
        spec: the survey.
        config: the sonar.
        out: the store's directory; must not exist.
        device: Warp device.
        dtype: storage type of the waterfalls ('float16' or 'float32').
        provenance: ``sonarsim.core.provenance.provenance_record(...)`` to store (default: made here).
        progress: one line per line rendered on stderr.
        renderer: a ``SwathRenderer`` of this spec and config to reuse.
    """
    from sonarsim.core.provenance import provenance_record
    from sonarsim.survey.render import SwathRenderer

    if dtype not in STORE_DTYPES:
        raise ConfigError(f"dtype must be one of {', '.join(STORE_DTYPES)} (got {dtype!r})", fields=("dtype",))
    out = check_store_path(out)
    started = time.perf_counter()
    renderer = renderer or SwathRenderer(config, spec, device=device)
    # staged in a locked folder beside ``out`` (a dead run's is removed by the next), then renamed
    with written_together(out) as (tmp,):
        group = open_v3_group(tmp, mode="w")
        group.attrs.update({
            **store_attrs(spec.geo_frame()),
            "version": __version__, "config": config.to_dict(), "survey": spec_to_dict(spec),
            "resolved_terrain": {**spec_to_dict(spec)["terrain"], "seed": renderer.terrain.seed},
            "units": "intensity linear (Lambert mu cos^2 with beam, spreading and TVG); lengths m; angles rad; time s",
            "comment": "x east, y north of the origin [m]; heading counter-clockwise from +x; roll starboard down "
                       "positive; pitch nose up positive; bin b covers slant range [b, b + 1) * bin_size_m; port is "
                       "left of the heading",
            "complete": False,
            **(provenance or provenance_record(device=str(renderer.device), argv=sys.argv)),
        })
        targets = group.create_group("targets", attributes={"class_names": list(CLASS_NAMES)})
        for name, (values, dims, attrs) in targets_arrays(_targets_arrays(spec, renderer), CLASS_NAMES).items():
            _write_array(targets, name, values, dims, attrs)
        _write_grid_mapping(targets, spec.geo_frame())
        pings = rays = 0
        render_s = 0.0
        for index in range(len(spec.lines)):
            t0 = time.perf_counter()
            line_pings, line_rays, line_render_s = _write_line(group, renderer, spec, config, index, dtype)
            pings, rays, render_s = pings + line_pings, rays + line_rays, render_s + line_render_s
            if progress:
                print(f"line {index + 1}/{len(spec.lines)}: {line_pings} pings in {time.perf_counter() - t0:.1f} s",
                      file=sys.stderr)
        group.attrs["complete"] = True
        _consolidate(tmp)
    return SurveySummary(out, len(spec.lines), pings, time.perf_counter() - started, render_s, rays)


def _consolidate(path: Path) -> None:
    """Consolidated metadata in the root ``zarr.json``: ``xarray.open_zarr`` reads every group from it.
    (zarr warns that consolidation is not yet in the v3 specification; zarr-python and xarray read it.)"""
    import warnings

    import zarr

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        zarr.consolidate_metadata(str(path))


def _write_line(group, renderer, spec: SurveySpec, config: SwathConfig, index: int, dtype: str):
    """Render line ``index`` block by block into ``line_{index:03d}``; returns (pings, rays, render s)."""
    from zarr.codecs import ZstdCodec

    line = spec.lines[index]
    nav = line_navigation(spec, config, index)
    count, bins = len(nav), config.bin_count
    g = group.create_group(f"line_{index:03d}", attributes={
        "start_xy_m": list(line.start_xy_m), "end_xy_m": list(line.end_xy_m), "heading_rad": line.heading_rad,
        "ping_count": count})
    chunks = (config.block_pings, bins)
    common = {"compressors": ZstdCodec(level=1), "fill_value": 0, "dimension_names": (PING_DIM, RANGE_DIM)}
    arrays = {side: g.create_array(name=side, shape=(count, bins), dtype=dtype, chunks=chunks,
                                   attributes=image_attrs(side, labels=False), **common) for side in SIDES}
    labels = {side: g.create_array(name=f"labels_{side}", shape=(count, bins), dtype="uint8", chunks=chunks,
                                   attributes=image_attrs(side, labels=True), **common) for side in SIDES}
    frame = spec.geo_frame()
    coords = line_arrays(nav.as_dict(), _geodetic(frame, nav.x_m, nav.y_m), bins, config.bin_size_m)
    for name, (values, dims, attrs) in coords.items():
        _write_array(g, name, values, dims, attrs)
    _write_grid_mapping(g, frame)
    rays, render_s = 0, 0.0
    slab_pings = SLAB_BLOCKS * config.block_pings
    image = np.empty((min(slab_pings, count), 2, bins), np.float32)
    label = np.empty((min(slab_pings, count), 2, bins), np.uint8)
    first = 0  # the slab's first ping
    t0 = time.perf_counter()
    with ThreadPoolExecutor(1, thread_name_prefix="swath-writer") as writer:
        pending = None
        for block in renderer.render_line(index):
            render_s += time.perf_counter() - t0
            a, b = block.first_ping - first, block.first_ping - first + len(block.image)
            image[a:b], label[a:b] = block.image, block.labels
            rays += block.ray_count
            if block.first_ping + len(block.image) in (first + len(image), count):  # the slab is full, or the line done
                if pending is not None:
                    pending.result()  # one slab in flight: host memory stays two slabs
                pending = writer.submit(_write_slab, arrays, labels, index, first, image[:b], label[:b], dtype)
                first += b
                image, label = np.empty_like(image), np.empty_like(label)
            t0 = time.perf_counter()
        if pending is not None:
            pending.result()
    return count, rays, render_s


def _write_slab(arrays: dict, labels: dict, index: int, first: int, image: np.ndarray, label: np.ndarray, dtype: str) -> None:
    """Write pings ``[first, first + len(image))`` of a line, each side's waterfall and labels in one
    assignment (whole chunks; zarr encodes them together), after the check that ``dtype`` holds them."""
    for s, side in enumerate(SIDES):
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, by value
            stored = image[:, s].astype(dtype)
        bad = unstorable_value(image[:, s], stored)
        if bad is not None:  # never a waterfall of inf reported as written
            raise DatasetError(f"line {index} {side} ping {first + bad[0][0]}: intensity {bad[1]:g} {bad[2]}; "
                               "use dtype float32 or a noise level a sonar can have", fields=('dtype',))
        arrays[side][first:first + len(image)] = stored
        labels[side][first:first + len(image)] = label[:, s]


# -- reading --------------------------------------------------------------------------------------
@dataclass
class StoredLine:
    """One line of a survey store, read into memory."""

    index: int
    port: np.ndarray
    """float32 [ping, bin]."""
    starboard: np.ndarray
    labels_port: np.ndarray
    labels_starboard: np.ndarray
    nav: dict[str, np.ndarray]
    """NAV_FIELDS and GEO_FIELDS -> float64 [ping]."""
    attrs: dict


def open_survey(path: str | os.PathLike):
    """The store's zarr group (read-only), after checking it is a complete survey store."""
    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise DatasetError(f"{path} is not a survey store (no zarr.json): make one with python -m sonarsim swath")
    group = open_v3_group(path, mode="r")
    if group.attrs.get("format") != FORMAT:
        raise DatasetError(f"{path} is not a survey store (format {group.attrs.get('format')!r})")
    version = group.attrs.get("format_version", 1)
    if version != FORMAT_VERSION:
        raise DatasetError(f"{path} is a survey store of format version {version}; this sonarsim reads version "
                           f"{FORMAT_VERSION} only: render the survey again with python -m sonarsim swath")
    if not group.attrs.get("complete"):
        raise DatasetError(f"{path} is incomplete: render it again")
    return group


def line_count(group) -> int:
    return len(group.attrs["survey"]["lines"])


def read_line(group, index: int, *, pings: slice = slice(None)) -> StoredLine:
    """Line ``index`` (optionally some of its pings) as numpy arrays."""
    if not 0 <= index < line_count(group):
        raise ConfigError(f"line {index} does not exist: the survey has {line_count(group)} line(s)")
    g = group[f"line_{index:03d}"]
    return StoredLine(
        index=index,
        port=np.asarray(g["port"][pings], np.float32),
        starboard=np.asarray(g["starboard"][pings], np.float32),
        labels_port=np.asarray(g["labels_port"][pings]),
        labels_starboard=np.asarray(g["labels_starboard"][pings]),
        nav={name: np.asarray(g[name][pings], np.float64) for name in (*NAV_FIELDS, *GEO_FIELDS)},
        attrs=dict(g.attrs),
    )


def read_targets(group) -> dict[str, np.ndarray]:
    t = group["targets"]
    return {name: np.asarray(t[name][...]) for name in t.array_keys() if name != GRID_MAPPING}


def block_mean(image: np.ndarray, rows_per_cell: int, cols_per_cell: int) -> np.ndarray:
    """Mean over blocks of ``rows_per_cell`` x ``cols_per_cell`` of a 2-D image; the last rows and
    columns that do not fill a block are dropped."""
    r, c = image.shape[0] // rows_per_cell, image.shape[1] // cols_per_cell
    if rows_per_cell == cols_per_cell == 1:
        return image
    return image[: r * rows_per_cell, : c * cols_per_cell].reshape(r, rows_per_cell, c, cols_per_cell).mean(axis=(1, 3))


def waterfall_display(line: StoredLine, *, max_rows: int = 2000, max_cols: int = 2000) -> np.ndarray:
    """uint8 [rows, cols] gray image of a line's waterfall: port on the left (far range at the left
    edge), starboard on the right, first ping at the bottom; block-averaged to at most
    ``max_rows`` x ``max_cols`` pixels."""
    full = np.concatenate([line.port[:, ::-1], line.starboard], axis=1)
    rows, cols = full.shape
    fr, fc = max(1, -(-rows // max_rows)), max(1, -(-cols // max_cols))
    return to_display(block_mean(full, fr, fc)[::-1], palette="gray")


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """An 8-bit image (gray [rows, cols] or RGB [rows, cols, 3]) as PNG, atomically."""
    import cv2

    data = image[..., ::-1] if image.ndim == 3 else image
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(data), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:  # pragma: no cover - cv2 failure
        raise OutputError(f"could not encode {path} as PNG")
    return atomic_write_bytes(path, encoded.tobytes())
