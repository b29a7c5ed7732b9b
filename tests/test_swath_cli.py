"""``python -m sonarsim swath``: the store, PNG, XTF and mosaic it writes, and one-line refusals."""

import json

import numpy as np
import pytest

from sonarsim.cli import main
from sonarsim.survey.mosaic import survey_mosaic
from sonarsim.survey.store import open_survey, read_line, read_targets

BLOCK = {"class_name": "block", "dims_m": [1.2, 1.0, 0.6], "yaw_rad": 0.0, "x_m": 38.0, "y_m": 24.0}


def _plan(tmp_path, **changes):
    plan = {"region_m": [0, 0, 60, 60], "lines": [{"start_xy_m": [50, 20], "end_xy_m": [50, 28]}],
            "targets": [BLOCK], "seed": 2}
    plan.update(changes)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    return path


def test_swath_writes_store_png_xtf_and_a_mosaic_with_the_target_where_it_lies(tmp_path):
    """A plan with one target renders into a complete store (navigation per ping, targets' ground
    truth), a waterfall PNG, one XTF per line and a mosaic whose brightest cells are at the target."""
    out = tmp_path / "s.zarr"
    argv = ["swath", "--out", str(out), "--plan", str(_plan(tmp_path)), "--range-m", "20", "--bin-size-m", "0.1",
            "--png", str(tmp_path / "w.png"), "--xtf", str(tmp_path / "xtf"), "--mosaic", str(tmp_path / "m.png"),
            "--mosaic-resolution-m", "0.5", "--device", "cpu", "--no-progress"]
    assert main(argv) == 0
    group = open_survey(out)
    line = read_line(group, 0)
    assert line.port.shape == (151, 200) and line.starboard.shape == (151, 200)
    assert set(line.nav) >= {"time_s", "x_m", "y_m", "heading_rad", "altitude_m", "roll_rad", "pitch_rad"}
    assert np.allclose(np.diff(line.nav["y_m"]), 2.0 * 2 * 20.0 / 1500.0)
    targets = read_targets(group)
    assert targets["class_index"].tolist() == [2] and targets["x_m"].tolist() == [38.0]
    assert (line.labels_port == 1).any() and not (line.labels_starboard == 1).any()  # northbound: x < 50 is port
    for name in ("w.png", "m.png", "xtf/line_000.xtf"):
        assert (tmp_path / name).stat().st_size > 0
    mosaic = survey_mosaic(group, resolution_m=0.5)
    assert mosaic.image.shape == (120, 120)
    row, col = np.unravel_index(np.nanargmax(mosaic.image), mosaic.image.shape)
    x, y = mosaic.origin_xy_m[0] + (col + 0.5) * 0.5, mosaic.origin_xy_m[1] - (row + 0.5) * 0.5
    assert abs(x - 38.0) <= 1.0 and abs(y - 24.0) <= 1.0
    assert np.isnan(mosaic.image[:, :40]).all()  # west of the swath: never ensonified


@pytest.mark.parametrize("extra, message", [
    pytest.param(["--range-m", "-5"], "--range-m", id="negative-range"),
    pytest.param(["--speed-mps", "0"], "--speed-mps", id="zero-speed"),
    pytest.param(["--region", "0", "0", "40", "40"], "outside the region", id="plan-outside-region"),
    pytest.param(["--altitude-m", "60"], "altitude_m", id="altitude-above-range"),
    pytest.param(["--origin", "85", "10"], "--origin", id="origin-north-of-utm"),
])
def test_bad_arguments_give_one_line_and_no_file(tmp_path, capsys, extra, message):
    """Each mistake exits 2 with one ``error:`` line naming it, before any file is written."""
    out = tmp_path / "s.zarr"
    argv = ["swath", "--out", str(out), "--plan", str(_plan(tmp_path)), "--device", "cpu", *extra]
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("error:") and err.count("\n") == 1 and message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]


@pytest.mark.parametrize("flag", ["--out", "--png", "--mosaic"])
def test_unwritable_path_gives_one_line_and_no_file(tmp_path, capsys, flag):
    """An output under a regular file (no folder can be made there) is refused before rendering."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    paths = {"--out": str(tmp_path / "s.zarr"), "--png": str(tmp_path / "w.png"), "--mosaic": str(tmp_path / "m.png")}
    paths[flag] = str(blocker / ("s.zarr" if flag == "--out" else "x.png"))
    argv = ["swath", "--plan", str(_plan(tmp_path)), "--device", "cpu"]
    for name, value in paths.items():
        argv += [name, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1 and flag in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "plan.json"]
