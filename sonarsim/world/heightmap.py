"""A user's bathymetry: a height grid read from a file, sampled where the renderers need heights.

File formats:

- npz: ``height_m`` float [rows, cols], the seabed height above the reference plane z = 0 [m]
  (rows along +y, north; columns along +x, east); ``resolution_m``, the grid spacing [m];
  optionally ``origin_xy_m``, the world (x, y) of element [0, 0] [m] (default (0, 0)).
- GeoTIFF (``.tif``/``.tiff``, read by ``tifffile``, the ``geotiff`` extra): one band of heights
  [m], square pixels (ModelPixelScaleTag) and, where given, the ModelTiepointTag that places them
  (pixel-is-area or pixel-is-point); its first row is the north edge. A pixel equal to the file's
  GDAL no-data value is refused (fill the holes first).

A scenario may give the origin instead (projected coordinates such as UTM are large: placing the map
in a local frame keeps the renderers' float32 precise) and an offset added to every height (a map of
elevations near -25 m takes 25 m, so that the seabed lies near z = 0, under the sonar's altitude).
Heights are sampled bilinearly; a point outside the grid is an error, never a silent edge value.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.core.errors import ConfigError

MAX_HEIGHTMAP_CELLS = 64_000_000
"""Largest grid read (rows x cols), about 256 MB of float32."""


@dataclass(frozen=True)
class Heightmap:
    """A height grid in the world frame."""

    height_m: np.ndarray
    """float32 [rows, cols]: height above z = 0 [m]; row i at y = origin_y + i * resolution."""
    resolution_m: float
    """Grid spacing [m]."""
    origin_xy_m: tuple[float, float]
    """World (x, y) of element [0, 0] [m]."""

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) covered [m]."""
        rows, cols = self.height_m.shape
        x0, y0 = self.origin_xy_m
        return x0, y0, x0 + (cols - 1) * self.resolution_m, y0 + (rows - 1) * self.resolution_m

    def covers(self, x_m: np.ndarray, y_m: np.ndarray) -> bool:
        x0, y0, x1, y1 = self.extent_m
        tol = 1e-6
        return bool(np.all((x_m >= x0 - tol) & (x_m <= x1 + tol) & (y_m >= y0 - tol) & (y_m <= y1 + tol)))

    def sample(self, x_m, y_m) -> np.ndarray:
        """Heights at world points, bilinear, float32 (the shape of ``x_m``) [m].

        Raises:
            ConfigError: a point lies outside the grid.
        """
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        if not self.covers(x, y):
            x0, y0, x1, y1 = self.extent_m
            raise ConfigError(f"the heightmap covers x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m, but the scene needs "
                              f"x {x.min():g}..{x.max():g} m, y {y.min():g}..{y.max():g} m: move the targets or "
                              "extend the map")
        rows, cols = self.height_m.shape
        u = np.clip((x - self.origin_xy_m[0]) / self.resolution_m, 0.0, cols - 1.0)
        v = np.clip((y - self.origin_xy_m[1]) / self.resolution_m, 0.0, rows - 1.0)
        c0 = np.minimum(np.floor(u).astype(np.int64), cols - 2)
        r0 = np.minimum(np.floor(v).astype(np.int64), rows - 2)
        fu, fv = u - c0, v - r0
        h = self.height_m.astype(np.float64)
        top = h[r0, c0] * (1 - fu) + h[r0, c0 + 1] * fu
        bottom = h[r0 + 1, c0] * (1 - fu) + h[r0 + 1, c0 + 1] * fu
        return (top * (1 - fv) + bottom * fv).astype(np.float32)


GEOTIFF_SUFFIXES = (".tif", ".tiff")
_PIXEL_SCALE_TAG, _TIEPOINT_TAG, _GEOKEYS_TAG, _NODATA_TAG = 33550, 33922, 34735, 42113
_RASTER_TYPE_KEY, _PIXEL_IS_POINT = 1025, 2


def _read_geotiff(path: str) -> tuple[np.ndarray, float, tuple[float, float]]:
    """(height_m [rows, cols] with row 0 south, resolution_m, origin_xy_m) of a one-band GeoTIFF."""
    try:
        import tifffile
    except ImportError:
        raise ConfigError(f"heightmap file {path}: reading GeoTIFF needs tifffile (pip install 'sonarsim[geotiff]')") from None
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            raster = np.asarray(page.asarray(), dtype=np.float64)
            tags = {tag.code: tag.value for tag in page.tags.values()}
    except (OSError, ValueError, tifffile.TiffFileError) as exc:
        raise ConfigError(f"heightmap file {path}: not a readable TIFF ({exc})") from None
    if raster.ndim != 2:
        raise ConfigError(f"heightmap file {path}: needs one band of heights (got shape {raster.shape})")
    scale = tags.get(_PIXEL_SCALE_TAG)
    if scale is None or len(scale) < 2 or not math.isclose(scale[0], scale[1], rel_tol=1e-6):
        raise ConfigError(f"heightmap file {path}: needs square pixels in its ModelPixelScaleTag (got {scale!r})")
    if _NODATA_TAG in tags:
        nodata = float(str(tags[_NODATA_TAG]).strip("\x00 "))
        if np.any(raster == nodata):
            raise ConfigError(f"heightmap file {path}: holds no-data pixels ({nodata:g}); fill them first")
    keys = tags.get(_GEOKEYS_TAG) or ()
    pairs = {keys[i]: keys[i + 3] for i in range(4, len(keys) - 3, 4)}
    centre = 0.0 if pairs.get(_RASTER_TYPE_KEY) == _PIXEL_IS_POINT else 0.5
    resolution = float(scale[0])
    tie = tags.get(_TIEPOINT_TAG) or (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    i, j, x, y = float(tie[0]), float(tie[1]), float(tie[3]), float(tie[4])
    rows = raster.shape[0]
    # Row 0 of the file is the north edge: flip, so that row 0 is the south one, as in the npz.
    origin = (x + (centre - i) * resolution, y - (rows - 1 + centre - j) * resolution)
    return raster[::-1].astype(np.float32), resolution, origin


@functools.lru_cache(maxsize=8)
def _read(path: str) -> tuple[np.ndarray, float, tuple[float, float]]:
    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"heightmap file {path}: no such file")
    if file.suffix.lower() in GEOTIFF_SUFFIXES:
        height, resolution, origin = _read_geotiff(path)
        return _checked(path, height, resolution, origin)
    if file.suffix.lower() != ".npz":
        raise ConfigError(f"heightmap file {path}: must be an .npz (height_m, resolution_m) or a GeoTIFF (.tif)")
    try:
        with np.load(file, allow_pickle=False) as data:
            if "height_m" not in data or "resolution_m" not in data:
                raise ConfigError(f"heightmap file {path}: needs arrays height_m and resolution_m (has {', '.join(data.files)})")
            height = np.asarray(data["height_m"], dtype=np.float32)
            resolution = float(np.asarray(data["resolution_m"]).reshape(()))
            origin = tuple(float(v) for v in np.asarray(data["origin_xy_m"]).reshape(-1)) if "origin_xy_m" in data else (0.0, 0.0)
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:
        raise ConfigError(f"heightmap file {path}: not a readable npz ({exc})") from None
    return _checked(path, height, resolution, origin)


def _checked(path: str, height: np.ndarray, resolution: float, origin) -> tuple[np.ndarray, float, tuple[float, float]]:
    if height.ndim != 2 or min(height.shape) < 2 or height.size > MAX_HEIGHTMAP_CELLS:
        raise ConfigError(f"heightmap file {path}: height_m must be 2-D, at least 2 x 2 and at most "
                          f"{MAX_HEIGHTMAP_CELLS} cells (got shape {height.shape})")
    if not np.all(np.isfinite(height)):
        raise ConfigError(f"heightmap file {path}: height_m holds NaN or infinite values")
    if not (math.isfinite(resolution) and resolution > 0):
        raise ConfigError(f"heightmap file {path}: resolution_m must be > 0 (got {resolution!r})")
    if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
        raise ConfigError(f"heightmap file {path}: origin_xy_m must be two finite numbers (got {origin!r})")
    height.setflags(write=False)
    return height, resolution, origin


def load_heightmap(path: str, origin_xy_m: tuple[float, float] | None = None, height_offset_m: float = 0.0) -> Heightmap:
    """Read a heightmap file (cached); ``origin_xy_m`` replaces the file's origin where given, and
    ``height_offset_m`` is added to every height [m]."""
    height, resolution, origin = _read(str(path))
    if height_offset_m:
        height = height + np.float32(height_offset_m)
    return Heightmap(height, resolution, tuple(float(v) for v in origin_xy_m) if origin_xy_m is not None else origin)
