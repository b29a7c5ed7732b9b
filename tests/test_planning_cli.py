"""``python -m planning``: survey results as JSON, plots, and one-line errors with exit 2."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _run(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "planning", *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_survey_paper_protocol_runs_in_seconds(tmp_path):
    """3 seeds x 100 exhaustive surveys finish in seconds and record config, seeds and metrics."""
    out = tmp_path / "nested" / "exhaustive.json"
    started = time.perf_counter()
    done = _run("survey", "--preset", "paper", "--policy", "exhaustive", "--seeds", "3",
                "--surveys", "100", "--out", str(out), "--no-progress")
    wall_s = time.perf_counter() - started
    assert done.returncode == 0, done.stderr
    assert wall_s < 20.0
    record = json.loads(out.read_text())
    assert record["seeds"] == [0, 1, 2] and record["survey_count"] == 300
    assert record["config"]["line_spacing_m"] == 100.0 and record["preset"] == "paper"
    assert record["commit"] and record["date_utc"] and record["policy"]["name"] == "exhaustive"
    metrics = record["metrics"]
    assert set(metrics["time_h"]) == {"mean", "sd"}
    assert metrics["views_per_target"] == {"mean": 6.0, "sd": 0.0}
    by_strategy = record["metrics_by_strategy"]
    assert by_strategy["asr"]["time_h"]["mean"] < by_strategy["sr"]["time_h"]["mean"]
    assert record["lawnmower"]["line_count"] == 12 and record["lawnmower"]["coverage_fraction"] == 1.0
    assert record["paper_table_i"]["time_h"] == {"mean": 7.380, "sd": 0.028}
    assert "T = " in done.stdout
    assert not list(out.parent.glob(".*.tmp")), "temporary file left behind"


def test_single_pass_with_plot(tmp_path):
    """Single pass takes the lawnmower's time (SD 0) and --plot writes a PNG."""
    out, png = tmp_path / "sp.json", tmp_path / "figs" / "sp.png"
    done = _run("survey", "--preset", "authors-code", "--policy", "single-pass", "--seeds", "1",
                "--surveys", "3", "--seed", "7", "--out", str(out), "--plot", str(png), "--no-progress")
    assert done.returncode == 0, done.stderr
    record = json.loads(out.read_text())
    assert record["seeds"] == [7]
    assert record["metrics"]["time_h"]["mean"] == pytest.approx(record["lawnmower"]["time_h"])
    assert record["metrics"]["time_h"]["sd"] == pytest.approx(0.0, abs=1e-12)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_targets_csv_layout(tmp_path):
    """A fixed layout from CSV is flown in every survey."""
    layout = tmp_path / "layout.csv"
    layout.write_text("x_m,y_m\n300,300\n900,1000\n")
    out = tmp_path / "fixed.json"
    done = _run("survey", "--policy", "first-k", "--k", "2", "--seeds", "1", "--surveys", "2",
                "--targets-csv", str(layout), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    metrics = json.loads(out.read_text())["metrics"]
    assert metrics["views_per_target"]["mean"] == 2.0 and metrics["time_h"]["sd"] == 0.0


def test_help_and_presets():
    """--help shows defaults; presets prints both presets side by side."""
    done = _run("survey", "--help")
    assert done.returncode == 0 and "--seed" in done.stdout and "(default: paper)" in done.stdout
    done = _run("presets")
    assert done.returncode == 0 and "authors-code" in done.stdout and "line_spacing_m" in done.stdout


@pytest.mark.parametrize(
    "args, fragment",
    [
        pytest.param(["--preset", "fast"], "invalid choice", id="bad-preset"),
        pytest.param(["--speed-mps", "-2"], "speed_mps must be > 0 (got -2.0)", id="negative-speed"),
        pytest.param(["--view-count", "0"], "view_count must be an integer >= 1", id="k-zero"),
        pytest.param(["--policy", "first-k"], "first-k needs --k", id="first-k-without-k"),
        pytest.param(["--policy", "first-k", "--k", "7"], "exceeds", id="k-above-view-count"),
        pytest.param(["--surveys", "0"], "--surveys must be >= 1", id="no-surveys"),
        pytest.param(["--seeds", "abc"], "invalid int value", id="seeds-not-int"),
        pytest.param(["--targets-csv", "OUTSIDE"], "outside the region", id="target-outside-region"),
        pytest.param(["--targets-csv", "missing.csv"], "No such file", id="missing-layout"),
    ],
)
def test_bad_input_prints_one_error_line_and_exits_2(tmp_path, args, fragment):
    """Bad input: exit 2, exactly one stderr line 'error: ...', no traceback."""
    if "OUTSIDE" in args:
        layout = tmp_path / "outside.csv"
        layout.write_text("x_m,y_m\n100,100\n1300,20\n")
        args = [str(layout) if a == "OUTSIDE" else a for a in args]
    if "missing.csv" in args:
        args = [str(tmp_path / a) if a == "missing.csv" else a for a in args]
    # A small run first; the case's flags come last, and argparse keeps the last occurrence.
    base = ["--seeds", "1", "--surveys", "2", "--out", str(tmp_path / "x.json"), "--no-progress"]
    done = _run("survey", *base, *args)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert fragment in lines[0]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "x.json").exists()
