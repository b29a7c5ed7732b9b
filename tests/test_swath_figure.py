"""Waterfall figure with axes (sonarsim.survey.figure, ``swath --png-axes``): metres on the axes,
a colour bar in dB, echoes drawn where they are."""

import json

import numpy as np
import pytest

from sonarsim.cli import main
from sonarsim.survey.figure import waterfall_figure
from sonarsim.survey.store import StoredLine


def _line(pings=300, bins=400, bin_size_m=0.05):
    """A synthetic line: dim seabed, a bright echo on port at 12.525 m slant range in pings
    100-109, and on starboard at 4.025 m in pings 200-209; 0.1 m between pings from along 0."""
    rng = np.random.default_rng(0)
    port = rng.uniform(0.01, 0.02, (pings, bins)).astype(np.float32)
    starboard = rng.uniform(0.01, 0.02, (pings, bins)).astype(np.float32)
    port[:, :40] = 0.0  # nadir gap
    starboard[:, :40] = 0.0
    port[100:110, 250] = 5.0
    starboard[200:210, 80] = 5.0
    nav = {"along_m": np.arange(pings) * 0.1}
    labels = np.zeros((pings, bins), np.uint8)
    return StoredLine(0, port, starboard, labels, labels, nav, {}), bin_size_m


@pytest.mark.parametrize("vertical, ylabel, ylim", [
    pytest.param("along", "along-track distance [m]", (-0.05, 29.95), id="along-track-m"),
    pytest.param("ping", "ping", (-0.5, 299.5), id="ping-number"),
])
def test_axes_are_slant_range_and_along_track_with_a_db_colour_bar(vertical, ylabel, ylim):
    """Horizontal axis: slant range from -range (port) to +range (starboard) [m]; vertical:
    along-track [m] or ping; a colour bar in dB whose top is near the echo's 10 log10(5); the
    brightest pixels sit at the echoes' slant ranges and pings."""
    line, bin_size_m = _line()
    figure = waterfall_figure(line, bin_size_m, vertical=vertical)
    ax, bar = figure.axes
    assert ax.get_xlim() == pytest.approx((-20.0, 20.0))
    assert ax.get_ylim() == pytest.approx(ylim)
    assert "slant range [m]" in ax.get_xlabel() and ax.get_ylabel() == ylabel
    assert "dB" in bar.get_ylabel()
    image = ax.images[0]
    data = np.asarray(image.get_array())
    vmin, vmax = image.get_clim()
    assert vmax - vmin == pytest.approx(40.0)
    assert data.min() == pytest.approx(vmin)  # the nadir gap's zeros take the bottom colour
    left, right, bottom, top = image.get_extent()
    rows, cols = data.shape
    hot_rows, hot_cols = np.nonzero(data >= 10.0 * np.log10(5.0) - 1e-6)
    x = left + (hot_cols + 0.5) * (right - left) / cols
    y = bottom + (hot_rows + 0.5) * (top - bottom) / rows
    port, starboard = x < 0, x > 0
    assert np.allclose(x[port], -12.525) and np.allclose(x[starboard], 4.025)
    scale = 0.1 if vertical == "along" else 1.0
    assert y[port].min() == pytest.approx(100 * scale) and y[port].max() == pytest.approx(109 * scale)
    assert y[starboard].min() == pytest.approx(200 * scale)


def test_swath_png_axes_writes_a_figure_and_needs_png(tmp_path, capsys):
    """``--png-axes`` draws --png as the figure (an RGBA PNG larger than the plain image's
    columns); without --png it is refused with one error line, before any rendering."""
    import cv2

    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"region_m": [0, 0, 60, 60], "lines": [{"start_xy_m": [50, 20], "end_xy_m": [50, 22]}]}))
    base = ["swath", "--plan", str(plan), "--range-m", "20", "--bin-size-m", "0.1", "--targets", "0",
            "--device", "cpu", "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a.zarr"), "--png-axes"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1 and "--png-axes" in err
    assert not (tmp_path / "a.zarr").exists()
    assert main([*base, "--out", str(tmp_path / "b.zarr"), "--png", str(tmp_path / "w.png"), "--png-axes", "ping"]) == 0
    image = cv2.imread(str(tmp_path / "w.png"), cv2.IMREAD_UNCHANGED)
    assert image.ndim == 3 and image.shape[1] > 400 and image.shape[0] > 300
