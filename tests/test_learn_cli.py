"""Tests of ``python -m learn``: train -> evaluate -> export-features, and user errors (exit 2, one
line on stderr, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from learn.cli.main import main
from learn.classifiers.export_features import load_feature_table
from learn.classifiers.frozen import FrozenClassifier
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)

TINY_FLAGS = ["--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A toy store and two-epoch gmvatr-avg and imvp checkpoints made through the CLI."""
    root = tmp_path_factory.mktemp("cli")
    store = make_toy_store(root / "toy.zarr", target_count=30)
    for kind in ("gmvatr-avg", "imvp"):
        assert main(["train", "--model", kind, "--data", str(store), "--out", str(root / f"{kind}.pt"),
                     "--epochs", "2", "--batch-size", "8", "--seed", "1", *TINY_FLAGS]) == 0
    return store, root


def test_evaluate_writes_metrics_probabilities_and_confusion(trained, capsys):
    """evaluate prints a table and confusion, and writes JSON (metrics, every target's
    probabilities) and a PNG."""
    store, root = trained
    out = root / "eval.json"
    assert main(["evaluate", "--checkpoint", str(root / "gmvatr-avg.pt"), "--data", str(store), "--split", "test",
                 "--json", str(out), "--device", "cpu", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "macro recall" in printed and "confusion matrix, 6 views" in printed
    result = json.loads(out.read_text())
    assert sorted(result["metrics"], key=int) == [str(n) for n in range(1, 7)]
    assert [result["metrics"][str(n)]["subset_count"] for n in range(1, 7)] == [6, 15, 20, 15, 6, 1]
    probabilities = np.array(result["predictions"]["probabilities"])
    assert probabilities.shape == (6, 63, 5)
    np.testing.assert_allclose(probabilities.sum(-1), 1.0, atol=1e-4)
    assert np.array(result["metrics"]["6"]["confusion"]).sum() == 6
    assert out.with_suffix(".confusion.png").stat().st_size > 1000


def test_evaluate_selected_view_counts_and_imvp_policy(trained, capsys):
    """--views 1,6 evaluates only those counts; IMVP also reports its greedy planner."""
    store, root = trained
    out = root / "imvp-eval.json"
    assert main(["evaluate", "--checkpoint", str(root / "imvp.pt"), "--data", str(store), "--views", "1,6",
                 "--json", str(out), "--device", "cpu", "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert list(result["metrics"]) == ["1", "6"]
    assert 1.0 <= result["imvp_policy"]["average_views"] <= 6.0
    assert "IMVP greedy policy" in capsys.readouterr().out


def test_export_features_layout_and_frozen_classifier(trained):
    """The exported table has the documented arrays, and the frozen classifier reproduces its
    subset probabilities from the stored features."""
    store, root = trained
    out = root / "features" / "gmvatr-avg.test.npz"
    assert main(["export-features", "--checkpoint", str(root / "gmvatr-avg.pt"), "--data", str(store),
                 "--split", "test", "--out", str(out), "--device", "cpu", "--no-progress"]) == 0
    table = load_feature_table(out)
    assert table["format"] == "learn.features/1" and table["model_kind"] == "gmvatr-avg"
    assert table["features"].shape == (6, 6, 8) and table["features"].dtype == np.float16
    assert table["subset_probs"].shape == (6, 64, 5) and np.isnan(table["subset_probs"][:, 0]).all()
    assert table["angles_rad"].shape == (6, 6) and table["classes"].shape == (6,)
    assert json.loads(table["sidecar_json"])["weights_sha256"] == table["checkpoint_sha256"]
    frozen = FrozenClassifier.from_checkpoint(root / "gmvatr-avg.pt")
    slots = [1, 3, 4]  # ascending, as in subset_probs; bitmask 0b11010
    probs = frozen.predict_proba(table["features"][2, slots].astype(np.float32), table["angles_rad"][2, slots])
    np.testing.assert_allclose(probs, table["subset_probs"][2, 0b11010].astype(np.float32), atol=2e-3)


def test_export_imvp_includes_bayes_net(trained):
    """The IMVP table carries the heads' outputs and the CPTs, without features if asked."""
    store, root = trained
    out = root / "imvp.test.npz"
    assert main(["export-features", "--checkpoint", str(root / "imvp.pt"), "--data", str(store), "--out", str(out),
                 "--no-features", "--device", "cpu", "--no-progress"]) == 0
    table = load_feature_table(out)
    assert "features" not in table and table["shape_obs"].shape == (6, 6)
    assert table["shape_cpt"].shape == (5, 6, 5) and table["volume_probs"].shape == (6, 6, 4)


def _assert_one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.parametrize("argv, needle", [
    pytest.param(["train", "--model", "gmvatr", "--data", "/nonexistent/store.zarr", "--out", "x.pt"],
                 "does not exist", id="missing-store"),
    pytest.param(["train", "--model", "resnet", "--data", "d", "--out", "x.pt"], "invalid choice", id="bad-model"),
    pytest.param(["train", "--model", "sv", "--data", "d", "--out", "x.pt", "--encoder-widths", "a,b"],
                 "comma-separated", id="bad-widths"),
    pytest.param(["train", "--model", "sv", "--data", "d", "--out", "x.pt", "--epochs", "0"], "--epochs", id="bad-epochs"),
    pytest.param(["evaluate", "--checkpoint", "missing.pt", "--data", "d"], "not found", id="missing-checkpoint"),
    pytest.param(["evaluate", "--checkpoint", "c.pt", "--data", "d", "--split", "validation"], "invalid choice",
                 id="bad-split"),
    pytest.param([], "required", id="no-command"),
])
def test_user_errors_exit_2_with_one_line(argv, needle, capsys):
    """User mistakes exit with status 2 and print exactly one `error: ...` line."""
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    assert needle in _assert_one_error_line(capsys)


@pytest.mark.parametrize("extra, needle", [
    pytest.param(["--views", "0..9"], "1..6", id="views-out-of-range"),
    pytest.param(["--views", "two"], "--views must look like", id="views-malformed"),
    pytest.param(["--fusion", "or"], "sv models only", id="fusion-on-graph-model"),
])
def test_bad_evaluate_options_exit_2(trained, extra, needle, capsys):
    """Bad --views and --fusion on a non-SV checkpoint are user errors."""
    store, root = trained
    code = main(["evaluate", "--checkpoint", str(root / "gmvatr-avg.pt"), "--data", str(store), "--device", "cpu",
                 "--no-progress", "--json", str(root / "unused.json"), *extra])
    assert code == 2 and needle in _assert_one_error_line(capsys)


def test_corrupted_checkpoint_exits_2(trained, tmp_path, capsys):
    """A corrupted checkpoint is refused with one line naming the file."""
    store, root = trained
    broken = tmp_path / "broken.pt"
    data = bytearray((root / "gmvatr-avg.pt").read_bytes())
    data[100] ^= 0xFF
    broken.write_bytes(bytes(data))
    broken.with_suffix(".json").write_text((root / "gmvatr-avg.json").read_text())
    code = main(["evaluate", "--checkpoint", str(broken), "--data", str(store), "--device", "cpu"])
    assert code == 2 and "broken.pt is corrupted" in _assert_one_error_line(capsys)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA message")
def test_cuda_without_a_device_exits_2(trained, capsys):
    """--device cuda on a machine without CUDA is a user error."""
    store, root = trained
    code = main(["evaluate", "--checkpoint", str(root / "gmvatr-avg.pt"), "--data", str(store), "--device", "cuda"])
    assert code == 2 and "no CUDA device" in _assert_one_error_line(capsys)


def test_module_entry_point_exit_code_and_stderr(tmp_path):
    """`python -m learn` run as a process: status 2, one stderr line, no traceback."""
    result = subprocess.run([sys.executable, "-m", "learn", "evaluate", "--checkpoint", str(tmp_path / "none.pt"),
                             "--data", str(tmp_path)], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"error: checkpoint sidecar {tmp_path / 'none.json'} not found; "
                                                  "a checkpoint needs both NAME.pt and NAME.json"]


@pytest.mark.parametrize("text, expected", [
    pytest.param(None, [1, 2, 3, 4, 5, 6], id="default-all"),
    pytest.param("1..6", [1, 2, 3, 4, 5, 6], id="range"),
    pytest.param("3", [3], id="single"),
    pytest.param("6,1,3", [1, 3, 6], id="list"),
    pytest.param("2..3,6", [2, 3, 6], id="mixed"),
])
def test_parse_view_counts(text, expected):
    """--views accepts ranges, single counts and lists."""
    from learn.classifiers.evaluate import parse_view_counts

    assert parse_view_counts(text, 6) == expected


def test_frozen_classifier_batch_matches_single_sets(trained):
    """The frozen classifier's batched call equals one call per view set."""
    _, root = trained
    frozen = FrozenClassifier.from_checkpoint(root / "gmvatr-avg.pt")
    rng = np.random.default_rng(0)
    features = rng.random((7, frozen.feature_dim)).astype(np.float32)
    angles = np.array([0.0, 2.1, 1.0, 0.0, 3.1, 4.2, 5.2], dtype=np.float32)
    batch = np.array([0, 0, 0, 1, 1, 1, 1])
    together = frozen.predict_proba_batch(features, angles, batch)
    np.testing.assert_allclose(together[0], frozen.predict_proba(features[:3], angles[:3]), atol=1e-6)
    np.testing.assert_allclose(together[1], frozen.predict_proba(features[3:], angles[3:]), atol=1e-6)


def test_fields_as_flags_replaces_whole_field_names_only():
    """The CLI's translation of a library message: each field it names becomes its flag, longer
    names first, and a field inside a longer name (eval_batch_size) or a path stays as written."""
    from learn.cli.base import ConfigFlag, fields_as_flags

    message = "batch_size must be >= 1 (got 0); eval_batch_size 2; lr nan; /data/lr.npz"
    flags = [ConfigFlag("--batch-size", "batch_size"), ConfigFlag("--lr", "lr")]
    assert fields_as_flags(message, flags) == "--batch-size must be >= 1 (got 0); eval_batch_size 2; --lr nan; /data/lr.npz"
    assert fields_as_flags("features_train t.npz was exported", {"features_train": "--features-train"}) == (
        "--features-train t.npz was exported")


def test_train_config_errors_reach_the_user_in_flags(capsys, tmp_path):
    """TrainConfig names its fields (min_delta); `learn train` shows the flag that set it."""
    from sonarsim.core.errors import ConfigError

    from learn.core.config import TrainConfig

    with pytest.raises(ConfigError, match=r"^min_delta must be >= 0"):
        TrainConfig(data_path="d", out_path="o.pt", min_delta=-1.0)
    store = make_toy_store(tmp_path / "toy.zarr", target_count=10)
    assert main(["train", "--model", "sv", "--data", str(store), "--out", str(tmp_path / "o.pt"), "--min-delta", "-1",
                 "--device", "cpu"]) == 2
    assert capsys.readouterr().err.strip() == "error: --min-delta must be >= 0 (got -1.0)"
