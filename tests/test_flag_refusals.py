"""Flags that used to be taken silently, refused in one line before any work: angles beyond one
turn (``--theta 1e300``), empty output paths (``--out ""`` fell back to a default name or to the
working folder) and counts where 0 meant "all" or "the default" (``--episodes 0``)."""

from __future__ import annotations

import argparse

import pytest

from sonarsim.core import argtypes

TINY_DATASET = ["--targets", "1", "--views", "1", "--rays-per-bin", "1", "--along-track-rays", "1", "--device", "cpu"]
POLICY_DATA = ["--policy", "p.pt", "--features", "f.npz"]


def _main(cli: str):
    if cli == "sonarsim":
        from sonarsim.cli import main
    elif cli == "learn":
        from learn.cli.main import main
    else:
        from planning.cli import main
    return main


CASES = [
    # (cli, argv, words in the one error line)
    pytest.param("sonarsim", ["render", "--theta", "1e300", "--device", "cpu"], "--theta", id="render-theta-1e300"),
    pytest.param("sonarsim", ["render", "--theta", "360.5", "--device", "cpu"], "-360 to 360", id="render-theta-past-turn"),
    pytest.param("sonarsim", ["render", "--yaw", "1e300", "--device", "cpu"], "--yaw", id="render-yaw-1e300"),
    pytest.param("sonarsim", ["render", "--yaw", "-720", "--device", "cpu"], "-360 to 360", id="render-yaw-negative"),
    pytest.param("sonarsim", ["render", "--out", "", "--device", "cpu"], "--out: expected a path", id="render-out-empty"),
    pytest.param("sonarsim", ["gallery", "--out", "", "--device", "cpu"], "--out: expected a path", id="gallery-out-empty"),
    pytest.param("sonarsim", ["dataset", "--out", "", *TINY_DATASET], "--out: expected a path", id="dataset-out-empty"),
    pytest.param("sonarsim", ["dataset", "--out", "ds", "--batch", "0", *TINY_DATASET], "--batch", id="dataset-batch-0"),
    pytest.param("sonarsim", ["swath", "--out", "", "--device", "cpu"], "--out: expected a path", id="swath-out-empty"),
    pytest.param("sonarsim", ["swath", "--out", "s.zarr", "--mosaic", "", "--device", "cpu"], "--mosaic: expected a path",
                 id="swath-mosaic-empty"),
    pytest.param("learn", ["train", "--model", "sv", "--data", "d", "--out", ""], "--out: expected a path",
                 id="train-out-empty"),
    pytest.param("learn", ["train", "--model", "sv", "--data", "d", "--out", "m.pt", "--max-targets", "0"],
                 "--max-targets", id="train-max-targets-0"),
    pytest.param("learn", ["evaluate", "--checkpoint", "c.pt", "--data", "d", "--json", ""], "--json: expected a path",
                 id="evaluate-json-empty"),
    pytest.param("learn", ["evaluate-policy", *POLICY_DATA, "--episodes", "0"], "--episodes", id="episodes-0"),
    pytest.param("learn", ["evaluate-policy", *POLICY_DATA, "--json", ""], "--json: expected a path",
                 id="evaluate-policy-json-empty"),
    pytest.param("planning", ["survey", "--out", ""], "--out: expected a path", id="survey-out-empty"),
    pytest.param("planning", ["evaluate", "--out", ""], "--out: expected a path", id="evaluate-out-empty"),
    pytest.param("planning", ["evaluate", "--workers", "0"], "--workers", id="evaluate-workers-0"),
    pytest.param("planning", ["evaluate", "--live-image-size", "0"], "--live-image-size", id="evaluate-live-size-0"),
    pytest.param("planning", ["swath-plan", "--out", ""], "--out: expected a path", id="swath-plan-out-empty"),
]


@pytest.mark.parametrize("cli, argv, words", CASES)
def test_flag_refused_in_one_line_before_any_work(cli, argv, words, tmp_path, monkeypatch, capsys):
    """Exit 2, exactly one stderr line ``error: ...`` naming the flag, and nothing written (the
    working folder, where an empty or default name would land, stays empty)."""
    monkeypatch.chdir(tmp_path)
    try:
        code = _main(cli)(argv)
    except SystemExit as exit_:  # argparse's usage errors
        code = exit_.code
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip() and "CUDA driver" not in line]
    assert code == 2, captured.err
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], captured.err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text, expected", [("360", 360.0), ("-360", -360.0), ("0", 0.0), ("59.5", 59.5)])
def test_angles_within_one_turn_are_taken(text, expected):
    """Every direction can still be given: -360 to 360 deg inclusive."""
    assert argtypes.angle_deg(text) == expected


@pytest.mark.parametrize("text", ["1e300", "360.0001", "-361", "inf", "nan", "abc"])
def test_angles_beyond_one_turn_are_refused(text):
    """Beyond one turn, or not a finite number: argparse's one-line usage error."""
    with pytest.raises(argparse.ArgumentTypeError):
        argtypes.angle_deg(text)


@pytest.mark.parametrize("text", ["", " ", "\t"])
def test_empty_paths_are_refused(text):
    """An empty (or blank) path names no file."""
    with pytest.raises(argparse.ArgumentTypeError, match="expected a path"):
        argtypes.path_text(text)


@pytest.mark.parametrize("field, value", [("yaw_rad", 1e300), ("tilt_rad", -7.0), ("roll_rad", 90.0)])
def test_pose_angles_beyond_one_turn_are_refused(field, value):
    """A target's pose angles (from a plan file, or any caller) are within one turn: 1e300, or
    degrees where radians belong, is refused naming the field."""
    from sonarsim.core.errors import ConfigError
    from sonarsim.world.targets import TargetSpec

    with pytest.raises(ConfigError, match=f"{field} must be within one turn"):
        TargetSpec("cylinder", (1.0, 0.3), **{field: value})
    assert getattr(TargetSpec("cylinder", (1.0, 0.3), **{field: 6.28}), field) == 6.28


def test_plan_target_yaw_1e300_refused_before_rendering(tmp_path, monkeypatch, capsys):
    """``sonarsim swath --plan`` whose target has ``yaw_rad`` 1e300: one ``error:`` line naming
    the field, exit 2, nothing written."""
    import json

    from sonarsim.cli import main

    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"lines": [{"start_xy_m": [100, 100], "end_xy_m": [100, 200]}],
                                "targets": [{"class_name": "cylinder", "dims_m": [1.0, 0.3], "x_m": 110, "y_m": 150,
                                             "yaw_rad": 1e300}]}))
    monkeypatch.chdir(tmp_path)
    code = main(["swath", "--plan", str(plan), "--out", "s.zarr", "--device", "cpu"])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip() and "CUDA driver" not in line]
    assert code == 2 and len(lines) == 1 and "yaw_rad must be within one turn" in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]
