"""Waterfall figure of a survey line with axes: slant range [m] across, along-track [m] or ping
number up, and a colour bar of the intensity in dB.

Port is drawn at negative slant range (left of the nadir, as a side scan display shows it),
starboard at positive; the first ping is at the bottom. The intensity is shown as
``10 log10(intensity)`` over ``dynamic_range_db`` below a high percentile of the line's samples;
bins with no echo (the nadir gap) take the bottom colour. matplotlib's Agg canvas only (no pyplot,
no global backend switch), imported when a figure is drawn.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sonarsim.core.errors import ConfigError

VERTICAL_AXES = ("along", "ping")
"""What the vertical axis counts: along-track distance [m] or ping number."""


def _levels_db(image: np.ndarray, *, percentile: float, dynamic_range_db: float) -> tuple[np.ndarray, float, float]:
    """(image in dB, vmin, vmax): zeros become vmin; vmax is a high percentile of the echoes."""
    echoes = image[image > 0]
    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(np.maximum(image, 0.0))
    vmax = float(np.percentile(10.0 * np.log10(echoes), percentile)) if echoes.size else 0.0
    vmin = vmax - dynamic_range_db
    return np.where(np.isfinite(db), np.maximum(db, vmin), vmin), vmin, vmax


def waterfall_figure(line, bin_size_m: float, *, vertical: str = "along", max_rows: int = 1500,
                     max_cols: int = 1500, percentile: float = 99.5, dynamic_range_db: float = 40.0):
    """A matplotlib ``Figure`` of a line's waterfall with axes and a colour bar in dB.

    Args:
        line: a ``swath_store.StoredLine`` (port, starboard float32 [ping, bin]; nav ``along_m``).
        bin_size_m: slant-range bin [m] (the store's ``config["bin_size_m"]``).
        vertical: 'along' (along-track distance from the line's start [m]) or 'ping' (ping number).
        max_rows, max_cols: the image is block-averaged to at most this many pixels (columns
            counted over both sides).
        percentile: the top of the colour scale, a percentile of the echoes' dB [%].
        dynamic_range_db: span of the colour scale [dB].
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sonarsim.survey.store import block_mean

    if vertical not in VERTICAL_AXES:
        raise ConfigError(f"vertical must be one of {', '.join(VERTICAL_AXES)} (got {vertical!r})")
    rows, bins = line.port.shape
    fr, fc = max(1, -(-rows // max_rows)), max(1, -(-2 * bins // max_cols))
    port, starboard = block_mean(line.port, fr, fc), block_mean(line.starboard, fr, fc)
    image_db, vmin, vmax = _levels_db(np.concatenate([port[:, ::-1], starboard], axis=1),
                                      percentile=percentile, dynamic_range_db=dynamic_range_db)
    half_m = port.shape[1] * fc * bin_size_m
    kept = port.shape[0] * fr
    if vertical == "along":
        along = np.asarray(line.nav["along_m"], np.float64)
        spacing = float(np.median(np.diff(along))) if len(along) > 1 else 0.0
        bottom, top = along[0] - 0.5 * spacing, along[kept - 1] + 0.5 * spacing
        ylabel = "along-track distance [m]"
    else:
        bottom, top = -0.5, kept - 0.5
        ylabel = "ping"
    figure = Figure(figsize=(8.0, 6.0), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    shown = ax.imshow(image_db, origin="lower", extent=(-half_m, half_m, bottom, top), aspect="auto",
                      cmap="copper", vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_xlabel("slant range [m] (port < 0 < starboard)")
    ax.set_ylabel(ylabel)
    ax.set_title(f"line {line.index:03d}")
    figure.colorbar(shown, ax=ax, label="intensity [dB re linear 1]")
    return figure


def write_waterfall_figure(path: str | os.PathLike, line, bin_size_m: float, *, vertical: str = "along",
                           dpi: int = 120) -> Path:
    """``waterfall_figure`` as a PNG at ``path``, atomically."""
    from sonarsim.core.atomic import atomic_write

    figure = waterfall_figure(line, bin_size_m, vertical=vertical)
    return atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=dpi, format="png"), suffix=".png")
