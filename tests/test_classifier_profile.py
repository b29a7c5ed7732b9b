"""``benchmarks/classifier_profile.py``: the profiled window is the steps asked for, and its figures
add up (on the CPU: no device time, host time per step within the wall time)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import classifier_profile  # noqa: E402

FLAGS = ["--", "--model", "gmvatr-avg", "--encoder-blocks", "1,1,1,1", "--batch-size", "4", "--device", "cpu"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_toy_store(tmp_path_factory.mktemp("profile") / "toy.zarr", target_count=30)


def test_window_of_steps_is_profiled_and_written(store, tmp_path):
    """Steps 1 to 3 of the epoch's 6 (21 train targets, batch 4): the JSON counts 3 steps, its wall
    time per step is positive, the host time of the window fits in its wall time (one thread),
    the top rows are sorted by host time, and the tables are written beside it."""
    status = classifier_profile.main(["--data", str(store), "--skip", "1", "--steps", "3", "--out", str(tmp_path),
                                      *FLAGS])
    assert status == 0
    record = json.loads((tmp_path / "classifier_profile_cpu.json").read_text())
    assert record["steps"] == 3 and record["wall_ms_per_step"] > 0
    assert record["device_ms_per_step"] is None and record["batch_norm_device_share"] is None
    assert 0 < record["host_ms_per_step"] <= record["wall_ms_per_step"] * 1.05
    hosts = [row["self_host_ms"] for row in record["top_ops"]]
    assert hosts == sorted(hosts, reverse=True) and all(row["calls"] >= 1 for row in record["top_ops"])
    assert any("batch_norm" in row["name"] for row in record["top_ops"])
    assert record["config"]["train_flags"] == FLAGS[1:] and record["commit"]
    assert "3 steps:" in (tmp_path / "classifier_profile_cpu.txt").read_text()
    import learn.classifiers.train as train

    assert not isinstance(train.train_step, classifier_profile.StepWindow)  # the wrapper is gone again


def test_window_past_the_epoch_is_a_one_line_error(store, tmp_path, capsys):
    status = classifier_profile.main(["--data", str(store), "--skip", "5", "--steps", "30", "--out", str(tmp_path),
                                      *FLAGS])
    assert status == 2
    assert "fewer than --skip + --steps = 35" in capsys.readouterr().err
    assert not (tmp_path / "classifier_profile_cpu.json").exists()
