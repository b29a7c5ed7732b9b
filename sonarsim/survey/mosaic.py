"""Geo-referenced mosaic of a survey store: every line, both sides, slant-range corrected.

Each sample of slant range r, recorded at a ping of altitude h, is placed at ground range
``sqrt(r^2 - h^2)`` (the flat-seabed slant-range correction every side scan mosaic makes)
across-track from the ping's position, to port or starboard of its heading; samples before the
first bottom return (r < h) are dropped. The mosaic's cell is the mean of the samples that fall
in it (north up, east right). Lines are read in blocks of pings, so memory stays bounded.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.core.errors import ConfigError
from sonarsim.oid.palette import display_level, gold_lut
from sonarsim.survey.store import SIDES, line_count, read_line, read_targets, write_png

MARK_COLOURS = {0: (255, 80, 80), 1: (80, 200, 255), 2: (120, 255, 120), 3: (255, 160, 40), 4: (230, 230, 230)}
"""RGB of each class's target mark (cylinder, cone, block, pyramid, rock)."""


@dataclass
class Mosaic:
    """Mean intensity on a north-up grid."""

    image: np.ndarray
    """float32 [rows, cols]: mean linear intensity; NaN where no sample fell."""
    origin_xy_m: tuple[float, float]
    """(x, y) of the top-left corner of the top-left cell [m] (x west edge, y north edge)."""
    resolution_m: float
    """Cell size [m]."""

    def cell_of(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of world points (floats, cell units)."""
        return (self.origin_xy_m[1] - np.asarray(y_m)) / self.resolution_m, (np.asarray(x_m) - self.origin_xy_m[0]) / self.resolution_m


MAX_MOSAIC_CELLS = 64_000_000
"""Largest mosaic [cells] (a 8,000 x 8,000 PNG)."""


def mosaic_shape(region_m, resolution_m: float) -> tuple[int, int]:
    """(rows, cols) of a mosaic of ``region_m`` (x0, y0, x1, y1) [m] at ``resolution_m`` [m]: checked
    before a survey is rendered, so that a mosaic too large is refused before the work."""
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ConfigError(f"resolution_m must be > 0 (got {resolution_m})", fields=("resolution_m",))
    x0, y0, x1, y1 = region_m
    cols, rows = int(math.ceil((x1 - x0) / resolution_m)), int(math.ceil((y1 - y0) / resolution_m))
    if float(rows) * cols > MAX_MOSAIC_CELLS:
        raise ConfigError(f"a {rows} x {cols} mosaic is too large (over {MAX_MOSAIC_CELLS:,} cells): "
                          "raise resolution_m", fields=("resolution_m",))
    return rows, cols


def survey_mosaic(group, *, resolution_m: float = 1.0, region_m=None, block_pings: int = 2048) -> Mosaic:
    """Mosaic of every line of a survey store over its region (or ``region_m``)."""
    survey = group.attrs["survey"]
    config = group.attrs["config"]
    x0, y0, x1, y1 = region_m or survey["region_m"]
    rows, cols = mosaic_shape((x0, y0, x1, y1), resolution_m)
    total = np.zeros(rows * cols, np.float64)
    count = np.zeros(rows * cols, np.float64)
    bin_size = float(config["bin_size_m"])
    for index in range(line_count(group)):
        pings = int(group[f"line_{index:03d}"].attrs["ping_count"])
        for a in range(0, pings, block_pings):
            line = read_line(group, index, pings=slice(a, min(a + block_pings, pings)))
            slant = (np.arange(line.port.shape[1]) + 0.5) * bin_size
            h = line.nav["altitude_m"][:, None]
            ground = np.sqrt(np.maximum(slant[None, :] ** 2 - h ** 2, 0.0))
            valid = slant[None, :] > h
            heading = line.nav["heading_rad"][:, None]
            port_x, port_y = -np.sin(heading), np.cos(heading)
            for sign, side in zip((1.0, -1.0), SIDES):
                values = getattr(line, side)
                x = line.nav["x_m"][:, None] + sign * ground * port_x
                y = line.nav["y_m"][:, None] + sign * ground * port_y
                col = np.floor((x - x0) / resolution_m).astype(np.int64)
                row = np.floor((y1 - y) / resolution_m).astype(np.int64)
                keep = valid & (col >= 0) & (col < cols) & (row >= 0) & (row < rows) & np.isfinite(values)
                cell = row[keep] * cols + col[keep]
                total += np.bincount(cell, weights=values[keep], minlength=rows * cols)
                count += np.bincount(cell, minlength=rows * cols)
    with np.errstate(invalid="ignore", divide="ignore"):
        image = np.where(count > 0, total / np.maximum(count, 1), np.nan).astype(np.float32)
    return Mosaic(image.reshape(rows, cols), (float(x0), float(y1)), float(resolution_m))


def mosaic_display(mosaic: Mosaic, targets: dict | None = None, *, mark_radius_px: int = 6) -> np.ndarray:
    """uint8 RGB [rows, cols, 3]: the mosaic in the gold palette (no data black), each target
    circled in its class's colour."""
    import cv2

    image = mosaic.image
    have = np.isfinite(image)
    level = np.zeros(image.shape, np.float64)
    if have.any():
        level[have] = display_level(image[have])
    rgb = np.ascontiguousarray(gold_lut()[(level * 255).round().astype(np.uint8)])
    rgb[~have] = 0
    if targets:
        rows, cols = mosaic.cell_of(targets["x_m"], targets["y_m"])
        for r, c, k in zip(rows, cols, targets["class_index"]):
            cv2.circle(rgb, (int(round(c)), int(round(r))), mark_radius_px, MARK_COLOURS[int(k)], 1, cv2.LINE_AA)
    return rgb


def write_mosaic_png(group, path: str | os.PathLike, *, resolution_m: float = 1.0) -> Path:
    """The survey's mosaic with its targets marked, as a PNG (atomically)."""
    mosaic = survey_mosaic(group, resolution_m=resolution_m)
    return write_png(path, mosaic_display(mosaic, read_targets(group)))
