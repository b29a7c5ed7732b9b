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
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core.atomic import atomic_write_bytes, check_name_lengths, written_together
from sonarsim.dataset.zarr_v3 import open_v3_group
from sonarsim.core.errors import ConfigError, DatasetError, OutputError
from sonarsim.core.storable import unstorable_value
from sonarsim.dataset.integrity import image_value_problem, thread_count
from sonarsim.oid.palette import to_display
from sonarsim.survey.spec import SurveySpec, SwathConfig, line_navigation, spec_to_dict
from sonarsim.survey.schema import (
    FORMAT, FORMAT_VERSION, GEO_FIELDS, GRID_MAPPING, NAV_FIELDS, PING_DIM, RANGE_DIM, SIDES, image_attrs,
    line_arrays, store_attrs, targets_arrays,
)
from sonarsim.world.targets import CLASS_NAMES

STORE_DTYPES = ("float16", "float32")
SLAB_BLOCKS = 4
"""Blocks of a line that one task of the writer pool converts, checks and writes, with one assignment
per array (whole chunks: a block is one chunk of each array, and zarr encodes a slab's together)."""
WRITE_THREADS = 8
"""Writer threads by default (fewer on a machine of fewer cores): they convert, check and hand chunks
to zarr, whose own threads compress and write them."""
SLABS_IN_FLIGHT_PER_THREAD = 2
"""Tasks (slabs, and each line's arrays and navigation) handed to the writer pool and not yet done, per
writer thread, before the rendering thread waits for the oldest (host memory: this many slabs per
thread)."""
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
    """Seconds in the renderer (tiles, casts, finalisation and the copies to the host)."""
    rays: int
    copy_s: float = 0.0
    """Seconds of ``render_s`` copying pixels and labels to the host."""
    write_wait_s: float = 0.0
    """Seconds the rendering thread waited for the writer pool (slabs in flight at the limit, and
    the last ones at the end)."""
    write_s: float = 0.0
    """Seconds of work of the writer pool, summed over its threads (conversion to the store's dtype,
    value checks, compression and writes of waterfalls, labels and navigation), overlapped with the
    render."""
    write_threads: int = 1
    """Threads of the writer pool."""
    setup_s: float = 0.0
    """Seconds before the first line: the renderer (where none was given), the store, its attributes
    and the targets."""
    finish_s: float = 0.0
    """Seconds after the last line's render: the last writes, the completion flag, the consolidated
    metadata."""

    def format(self) -> str:
        return (f"{self.path}: {self.lines} line(s), {self.pings} pings in {self.wall_s:.1f} s "
                f"({self.pings / max(self.wall_s, 1e-9):.0f} pings/s, {self.rays / 1e6:.1f} M rays)")


def _geodetic(frame, x_m, y_m) -> dict[str, np.ndarray]:
    """GEO_FIELDS of local points (float64 arrays of one shape)."""
    lon, lat = frame.lonlat(x_m, y_m)
    easting, northing = frame.utm(x_m, y_m)
    return {"lat_deg": lat, "lon_deg": lon, "easting_m": easting, "northing_m": northing}


def _targets_arrays(spec: SurveySpec, renderer, frame) -> dict[str, np.ndarray]:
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
        **_geodetic(frame, x, y),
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
    write_threads: int | None = None,
) -> SurveySummary:
    """Render every line of a survey into a new Zarr store at ``out`` (layout in the module docstring).

    The rendering thread only renders: each slab of ``SLAB_BLOCKS`` blocks, and each line's
    navigation, goes to a pool of writer threads (conversion, checks, compression and writes release
    the GIL) while the next blocks and lines render. The stored bytes do not depend on the pool.

    Args:
        spec: the survey.
        config: the sonar.
        out: the store's directory; must not exist.
        device: Warp device.
        dtype: storage type of the waterfalls ('float16' or 'float32').
        provenance: ``sonarsim.core.provenance.provenance_record(...)`` to store (default: made here).
        progress: one line per line rendered on stderr.
        renderer: a ``SwathRenderer`` of this spec and config to reuse.
        write_threads: threads of the writer pool (default: ``WRITE_THREADS``, at most the machine's cores).
    """
    from sonarsim.core.provenance import provenance_record
    from sonarsim.survey.render import SwathRenderer

    if dtype not in STORE_DTYPES:
        raise ConfigError(f"dtype must be one of {', '.join(STORE_DTYPES)} (got {dtype!r})", fields=("dtype",))
    if write_threads is not None and (isinstance(write_threads, bool) or not isinstance(write_threads, int)
                                      or write_threads < 1):
        raise ConfigError(f"write_threads must be an integer >= 1 (got {write_threads!r})", fields=("write_threads",))
    out = check_store_path(out)
    started = time.perf_counter()
    renderer = renderer or SwathRenderer(config, spec, device=device)
    frame = spec.geo_frame()  # one frame: its coordinate transformers cost tens of ms to build
    totals = {"pings": 0, "rays": 0, "render_s": 0.0, "copy_s": 0.0}
    # staged in a locked folder beside ``out`` (a dead run's is removed by the next), then renamed
    with written_together(out) as (tmp,), _WriterPool(write_threads or min(WRITE_THREADS, thread_count())) as writer:
        group = open_v3_group(tmp, mode="w")
        group.attrs.update({
            **store_attrs(frame),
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
        writer.submit(_write_arrays, targets, targets_arrays(_targets_arrays(spec, renderer, frame), CLASS_NAMES),
                      frame)
        setup_s = time.perf_counter() - started
        lines = [_submit_line(group, spec, config, 0, dtype, frame, writer)] if spec.lines else []
        for index in range(len(spec.lines)):
            t0 = time.perf_counter()
            if index + 1 < len(spec.lines):  # the next line's arrays and navigation, written while this one renders
                lines.append(_submit_line(group, spec, config, index + 1, dtype, frame, writer))
            line_pings = _render_line(renderer, config, index, lines[index], dtype, writer, totals)
            if progress:
                print(f"line {index + 1}/{len(spec.lines)}: {line_pings} pings in {time.perf_counter() - t0:.1f} s",
                      file=sys.stderr)
        rendered = time.perf_counter()
        writer.drain()
        group.attrs["complete"] = True
        _consolidate(tmp)
    ended = time.perf_counter()
    return SurveySummary(out, len(spec.lines), totals["pings"], ended - started, totals["render_s"], totals["rays"],
                         copy_s=totals["copy_s"], write_wait_s=writer.wait_s, write_s=writer.busy_s,
                         write_threads=writer.threads, setup_s=setup_s, finish_s=ended - rendered)


class _WriterPool:
    """The survey's writer threads: tasks run while the rendering thread goes on, at most
    ``SLABS_IN_FLIGHT_PER_THREAD`` per thread in flight; a task's error is raised in the order the
    tasks were submitted (so the first bad ping of a survey is the one reported), and leaving the
    pool, normally or by an error, waits for the running tasks (none writes into a removed staging
    folder) and cancels the queued ones. Tasks start in submission order, so a task may wait for
    the result of one submitted before it."""

    def __init__(self, threads: int):
        self.threads = threads
        self.pool = ThreadPoolExecutor(threads, thread_name_prefix="swath-writer")
        self.pending: deque = deque()
        self.wait_s = 0.0
        """Seconds the submitting thread waited for tasks."""
        self.task_s: list[float] = []
        """Seconds of each finished task."""

    @property
    def busy_s(self) -> float:
        """Seconds of the finished tasks, summed."""
        return sum(self.task_s)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)

    def submit(self, task, *args) -> Future:
        """Run ``task(*args)`` on the pool (its future); first wait for the oldest tasks while too many
        are in flight."""
        future = self.pool.submit(self._timed, task, *args)
        self.pending.append(future)
        while self.pending and (len(self.pending) > SLABS_IN_FLIGHT_PER_THREAD * self.threads or self.pending[0].done()):
            self._finish_oldest()
        return future

    def drain(self) -> None:
        """Wait for every task."""
        while self.pending:
            self._finish_oldest()

    def _finish_oldest(self) -> None:
        began = time.perf_counter()
        self.pending.popleft().result()
        self.wait_s += time.perf_counter() - began

    def _timed(self, task, *args):
        began = time.perf_counter()
        try:
            return task(*args)
        finally:
            self.task_s.append(time.perf_counter() - began)  # list.append is atomic


def _consolidate(path: Path) -> None:
    """Consolidated metadata in the root ``zarr.json``: ``xarray.open_zarr`` reads every group from it.
    (zarr warns that consolidation is not yet in the v3 specification; zarr-python and xarray read it.)"""
    import warnings

    import zarr

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        zarr.consolidate_metadata(str(path))


def _submit_line(group, spec: SurveySpec, config: SwathConfig, index: int, dtype: str, frame,
                 writer: _WriterPool) -> tuple[int, Future]:
    """Hand the writer the creation of line ``index``'s group and arrays, then its navigation
    arrays; returns (pings, the future of ``_create_line``)."""
    line = spec.lines[index]
    nav = line_navigation(spec, config, index)
    # the geodetic coordinates here: a pyproj transformer is rebuilt in every thread that uses it
    coords = line_arrays(nav.as_dict(), _geodetic(frame, nav.x_m, nav.y_m), config.bin_count, config.bin_size_m)
    attrs = {"start_xy_m": list(line.start_xy_m), "end_xy_m": list(line.end_xy_m), "heading_rad": line.heading_rad,
             "ping_count": len(nav)}
    created = writer.submit(_create_line, group, f"line_{index:03d}", attrs, (len(nav), config.bin_count),
                            config.block_pings, dtype)
    writer.submit(_write_line_arrays, created, coords, frame)
    return len(nav), created


def _create_line(group, name: str, attrs: dict, shape: tuple[int, int], chunk_pings: int, dtype: str):
    """A line's group and its waterfall and label arrays, empty: (group, {side: waterfall}, {side: labels})."""
    from zarr.codecs import ZstdCodec

    g = group.create_group(name, attributes=attrs)
    # write_empty_chunks: the slab writer leaves out the all-zero chunks itself (``_write_rows``)
    common = {"shape": shape, "chunks": (chunk_pings, shape[1]), "compressors": ZstdCodec(level=1), "fill_value": 0,
              "dimension_names": (PING_DIM, RANGE_DIM), "config": {"write_empty_chunks": True}}
    arrays = {side: g.create_array(name=side, dtype=dtype, attributes=image_attrs(side, labels=False), **common)
              for side in SIDES}
    labels = {side: g.create_array(name=f"labels_{side}", dtype="uint8", attributes=image_attrs(side, labels=True),
                                   **common) for side in SIDES}
    return g, arrays, labels


def _write_line_arrays(created: Future, coords: dict, frame) -> None:
    _write_arrays(created.result()[0], coords, frame)


def _render_line(renderer, config: SwathConfig, index: int, line: tuple[int, Future], dtype: str,
                 writer: _WriterPool, totals: dict) -> int:
    """Render line ``index`` block by block, its slabs written by ``writer`` into the arrays that
    ``line`` (``_submit_line``'s) will hold; adds its pings, rays, render and copy seconds to
    ``totals``; returns its pings."""
    count, created = line
    slab: list = []
    t0 = time.perf_counter()
    for block in renderer.render_line(index):
        totals["render_s"] += time.perf_counter() - t0
        totals["copy_s"] += block.copy_s
        totals["rays"] += block.ray_count
        slab.append(block)
        if len(slab) == SLAB_BLOCKS or block.first_ping + len(block.image) == count:
            writer.submit(_write_slab, created, index, slab, dtype, config.block_pings)
            slab = []
        t0 = time.perf_counter()
    totals["pings"] += count
    return count


def _write_arrays(group, arrays: dict, frame) -> None:
    """Whole arrays (``schema``'s ``name -> (values, dims, attrs)``) and the grid mapping into a group."""
    for name, (values, dims, attrs) in arrays.items():
        _write_array(group, name, values, dims, attrs)
    _write_grid_mapping(group, frame)


def _write_slab(created: Future, index: int, blocks: list, dtype: str, chunk_pings: int) -> None:
    """Write consecutive blocks of a line (the first at a chunk's start) into its arrays (``created``,
    ``_create_line``'s), each side's waterfall and labels in one assignment (whole chunks; zarr
    encodes them together), after the check that ``dtype`` holds them."""
    _, arrays, labels = created.result()
    first = blocks[0].first_ping
    image = np.concatenate([b.image for b in blocks]) if len(blocks) > 1 else blocks[0].image
    label = np.concatenate([b.labels for b in blocks]) if len(blocks) > 1 else blocks[0].labels
    for s, side in enumerate(SIDES):
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, by value
            stored = image[:, s].astype(dtype)
        # the bit test answers as unstorable_value does, without numpy's float16 comparisons
        bad = unstorable_value(image[:, s], stored) if image_value_problem(stored) is not None else None
        if bad is not None:  # never a waterfall of inf reported as written
            raise DatasetError(f"line {index} {side} ping {first + bad[0][0]}: intensity {bad[1]:g} {bad[2]}; "
                               "use dtype float32 or a noise level a sonar can have", fields=('dtype',))
        _write_rows(arrays[side], first, stored, chunk_pings)
        _write_rows(labels[side], first, label[:, s], chunk_pings)


def _write_rows(array, first: int, values: np.ndarray, chunk_rows: int) -> None:
    """``array[first:first + len(values)] = values`` for an array of ``write_empty_chunks`` True whose
    chunks are ``chunk_rows`` rows (``first`` a chunk's first), leaving out the chunks whose bits are
    all zero, which zarr's default (``write_empty_chunks`` False, fill value 0) does not store either.
    Zarr's own test of that compares bit patterns on its one event-loop thread, slowly for float16;
    this one runs on the writer's thread. The stored files are the same."""
    starts = range(0, len(values), chunk_rows)
    kept = [bool(np.any(values[a:a + chunk_rows].view(f"u{values.dtype.itemsize}"))) for a in starts]
    if all(kept):
        array[first:first + len(values)] = values
        return
    for a, keep in zip(starts, kept):
        if keep:
            array[first + a:first + a + chunk_rows] = values[a:a + chunk_rows]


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
