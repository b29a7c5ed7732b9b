"""The render and gallery commands: outputs, bad input, and Warp's kernel cache."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args, cwd, env=None):
    return subprocess.run(
        [sys.executable, "-m", "sonarsim", *args], cwd=cwd, capture_output=True, text=True, env=env, timeout=300
    )


def error_lines(stderr: str) -> list[str]:
    """stderr lines other than Warp's notice that no CUDA driver exists on a CPU machine."""
    return [line for line in stderr.splitlines() if line.strip() and "CUDA driver" not in line]


def test_render_default_png_and_npz(tmp_path):
    """The README's command writes <target>_theta<deg>.png; .npz holds every array and the meta."""
    done = run_cli("render", "--target", "cone", "--theta", "60", "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    png = tmp_path / "cone_theta60.png"
    assert done.stdout.strip() == png.name and png.stat().st_size > 1000
    import cv2

    assert cv2.imread(str(png), cv2.IMREAD_UNCHANGED).shape == (120, 120)
    done = run_cli("render", "--target", "block", "--dims", "0.6", "0.4", "0.3", "--yaw", "30",
                   "--theta", "45", "--out", "v.npz", "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    with np.load(tmp_path / "v.npz") as data:
        assert data["image"].shape == (120, 120) and data["image"].dtype == np.float32
        assert data["labels"].dtype == np.uint8
        assert data["range_m"].shape == (120,) and data["along_m"].shape == (120,)
        meta = json.loads(str(data["meta"]))
    assert meta["class_name"] == "block" and meta["theta_deg"] == 45.0
    assert meta["scene"]["target"]["dims_m"] == [0.6, 0.4, 0.3]
    assert np.isclose(meta["scene"]["target"]["yaw_rad"], np.radians(30))


def test_gold_palette_png(tmp_path):
    """--palette gold writes an RGB PNG."""
    done = run_cli("render", "--palette", "gold", "--out", "g.png", "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    import cv2

    assert cv2.imread(str(tmp_path / "g.png"), cv2.IMREAD_UNCHANGED).shape == (120, 120, 3)


@pytest.mark.parametrize(
    "args, words",
    [
        pytest.param(["--target", "sphere"], ["sphere", "cylinder", "rock"], id="unknown-target"),
        pytest.param(["--theta", "abc"], ["theta", "abc"], id="non-numeric-theta"),
        pytest.param(["--theta", "inf"], ["theta", "finite"], id="infinite-theta"),
        pytest.param(["--theta", "nan"], ["theta", "finite"], id="nan-theta"),
        pytest.param(["--target", "block", "--dims", "0.5", "-0.2", "0.3"], ["width", "> 0"], id="negative-dims"),
        pytest.param(["--target", "cone", "--dims", "0", "0.4"], ["base_diameter", "> 0"], id="zero-dims"),
        pytest.param(["--target", "cylinder", "--dims", "1", "2", "3"], ["length diameter"], id="wrong-dim-count"),
        pytest.param(["--out", "missing/dir/x.png"], ["does not exist"], id="missing-folder"),
        pytest.param(["--out", "x.jpg"], [".png", ".npz"], id="bad-suffix"),
        pytest.param(["--device", "tpu"], ["cpu", "cuda"], id="bad-device"),
    ],
)
def test_bad_input_one_line_exit_2_no_file(tmp_path, args, words):
    """Bad input: one 'error:' line naming the problem, exit 2, no traceback, no file left."""
    done = run_cli("render", *args, cwd=tmp_path)
    assert done.returncode == 2
    lines = error_lines(done.stderr)
    assert len(lines) == 1 and lines[0].startswith("error:"), done.stderr
    assert "Traceback" not in done.stderr
    for word in words:
        assert word in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_unwritable_folder(tmp_path):
    """A folder nobody can create files in (/proc, even for root) gives one line and exit 2."""
    done = run_cli("render", "--out", "/proc/sonarsim_view.png", "--device", "cpu", cwd=tmp_path)
    lines = error_lines(done.stderr)
    assert done.returncode == 2 and len(lines) == 1 and "cannot write" in lines[0], done.stderr
    assert not Path("/proc/sonarsim_view.png").exists()


def test_output_that_is_a_folder(tmp_path):
    """A path naming an existing folder is refused with one line."""
    (tmp_path / "x.png").mkdir()
    done = run_cli("render", "--out", "x.png", "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 2 and "is a folder" in done.stderr


def test_kernel_cache_is_reused(tmp_path):
    """The second run compiles nothing: Warp's kernel cache under WARP_CACHE_PATH is reused."""
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cache"))
    first = run_cli("render", "--out", "a.png", "--device", "cpu", cwd=tmp_path, env=env)
    assert first.returncode == 0, first.stderr
    modules = sorted(p for p in (tmp_path / "cache").rglob("*") if "sonarsim" in p.name)
    assert modules, "no sonarsim module in the kernel cache"
    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "cache").rglob("*") if p.is_file()}
    second = run_cli("render", "--out", "b.png", "--device", "cpu", cwd=tmp_path, env=env)
    assert second.returncode == 0, second.stderr
    after = {p: p.stat().st_mtime_ns for p in (tmp_path / "cache").rglob("*") if p.is_file()}
    assert after == stamp


def test_gallery(tmp_path):
    """The contact sheet has five class rows and six angle columns."""
    done = run_cli("gallery", "--out", "sheet.png", "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    import cv2

    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet.shape[0] > 5 * 120 and sheet.shape[1] > 6 * 120
