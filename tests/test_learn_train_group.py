"""Tests of ``learn train-group``: each run of a group trains exactly as it would alone, an
interrupted group resumes its unfinished runs and skips its finished ones, and bad flags give one
error line."""

from __future__ import annotations

import csv
import json

import pytest
import torch

import learn.classifiers.train_group as train_group_module
from learn.classifiers.checkpoint import load_checkpoint
from learn.cli.main import main
from learn.core.config import AugmentConfig, ModelConfig, TrainConfig
from sonarsim.core.errors import ConfigError
from learn.classifiers.resume import resume_path
from learn.classifiers.train import train
from learn.classifiers.train_group import train_group
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_models import TINY_ENCODER

GROUP = [("gmvatr-avg", 0), ("sv", 0), ("gmvatr-avg", 1), ("sv", 1)]
"""(model, seed) of the group under test: two models x two seeds."""


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory):
    return make_toy_store(tmp_path_factory.mktemp("group") / "toy.zarr", target_count=30)


def _config(store, out, kind, seed, **overrides):
    values = dict(data_path=str(store), out_path=str(out), model=ModelConfig(kind=kind, encoder=TINY_ENCODER, dropout=0.3),
                  augment=AugmentConfig(), epochs=2, batch_size=8, seed=seed, device="cpu", progress=False,
                  save_dtype="float32")
    values.update(overrides)
    return TrainConfig(**values)


def _weights(path):
    return load_checkpoint(path, device="cpu").model.state_dict()


def _assert_same_weights(path_a, path_b):
    a, b = _weights(path_a), _weights(path_b)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), f"{key} differs between {path_a} and {path_b}"


@pytest.fixture(scope="module")
def separate_runs(toy_store, tmp_path_factory):
    """Each (model, seed) of GROUP trained alone by ``learn train``'s library function."""
    root = tmp_path_factory.mktemp("separate")
    return {(kind, seed): train(_config(toy_store, root / f"seed{seed}" / f"{kind}.pt", kind, seed))
            for kind, seed in GROUP}


def test_group_runs_match_separate_runs(toy_store, separate_runs, tmp_path):
    """Every run of a 2-model x 2-seed group ends with bit-identical weights (on the CPU, one thread) and
    the same per-epoch log as the same run trained alone: each run keeps its own data order,
    augmentation, dropout and capture-order draws however the runs' steps interleave."""
    configs = [_config(toy_store, tmp_path / f"seed{seed}" / f"{kind}.pt", kind, seed) for kind, seed in GROUP]
    paths = train_group(configs)
    assert [str(p) for p in paths] == [c.out_path for c in configs]
    for (kind, seed), path in zip(GROUP, paths):
        _assert_same_weights(path, separate_runs[(kind, seed)])
        group_sidecar = json.loads(path.with_suffix(".json").read_text())
        alone_sidecar = json.loads(separate_runs[(kind, seed)].with_suffix(".json").read_text())
        for key in ("val_accuracy", "test_accuracy", "best_epoch", "epochs_run", "seed", "model_config"):
            assert group_sidecar[key] == alone_sidecar[key], key
        logs = [list(csv.DictReader(p.with_name(p.stem + ".train-log.csv").open())) for p in
                (path, separate_runs[(kind, seed)])]
        assert [(r["train_loss"], r["val_accuracy"]) for r in logs[0]] == \
               [(r["train_loss"], r["val_accuracy"]) for r in logs[1]]
    # the seeds differ, so the check above would catch runs that shared one random stream
    seed0, seed1 = _weights(paths[0]), _weights(paths[2])
    assert any(not torch.equal(seed0[key], seed1[key]) for key in seed0)


class _Interrupt(Exception):
    """Stands for Ctrl-C or a lost machine in the middle of a group."""


def test_interrupted_group_resumes_and_skips_finished_runs(toy_store, separate_runs, tmp_path, monkeypatch):
    """A group stopped after sv seed 0 has finished and gmvatr-avg seed 1 has saved its first epoch:
    started again, it skips the finished run (its files untouched), continues the other from epoch 1
    (one more log row), and ends with the weights of the uninterrupted run."""
    members = [("sv", 0), ("gmvatr-avg", 1)]
    configs = [_config(toy_store, tmp_path / f"seed{seed}" / f"{kind}.pt", kind, seed, resume=True)
               for kind, seed in members]
    end_epoch = train_group_module.RunProgress.end_epoch
    calls = []

    def interrupting_end_epoch(self, train_loss):
        calls.append((self.run.cfg.model.kind.value, self.epoch + 1))
        if calls[-1] == ("gmvatr-avg", 2):
            raise _Interrupt
        return end_epoch(self, train_loss)

    monkeypatch.setattr(train_group_module.RunProgress, "end_epoch", interrupting_end_epoch)
    with pytest.raises(_Interrupt):
        train_group(configs)
    finished, unfinished = (tmp_path / "seed0" / "sv.pt"), (tmp_path / "seed1" / "gmvatr-avg.pt")
    assert finished.with_suffix(".json").exists() and not unfinished.with_suffix(".json").exists()
    assert resume_path(unfinished).exists()
    finished_bytes = finished.read_bytes()

    monkeypatch.setattr(train_group_module.RunProgress, "end_epoch", end_epoch)
    prepared = []
    prepare_run = train_group_module.prepare_run
    monkeypatch.setattr(train_group_module, "prepare_run",
                        lambda cfg, splits: prepared.append(cfg.model.kind.value) or prepare_run(cfg, splits))
    train_group(configs)
    assert prepared == ["gmvatr-avg"], "the finished run must be skipped"
    assert finished.read_bytes() == finished_bytes
    log = list(csv.DictReader(unfinished.with_name("gmvatr-avg.train-log.csv").open()))
    assert [row["epoch"] for row in log] == ["1", "2"]
    assert not resume_path(unfinished).exists()
    _assert_same_weights(unfinished, separate_runs[("gmvatr-avg", 1)])
    _assert_same_weights(finished, separate_runs[("sv", 0)])


def test_group_refuses_runs_of_different_data(toy_store, tmp_path):
    """Runs that would read different targets (train_targets) or write one file cannot share a group."""
    a = _config(toy_store, tmp_path / "a.pt", "sv", 0)
    with pytest.raises(ConfigError, match="train_targets"):
        train_group([a, _config(toy_store, tmp_path / "b.pt", "sv", 1, train_targets=5)])
    with pytest.raises(ConfigError, match="out_path"):
        train_group([a, _config(toy_store, tmp_path / "a.pt", "gmvatr", 1)])


def _assert_one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.parametrize("extra, needle", [
    pytest.param(["--models", "gmvatr,foo", "--seeds", "0"], "unknown model 'foo'", id="unknown-model"),
    pytest.param(["--models", "sv,sv", "--seeds", "0"], "named twice", id="model-twice"),
    pytest.param(["--models", "sv", "--seeds", "0,x"], "--seeds", id="bad-seed"),
    pytest.param(["--models", "sv", "--seeds", "1,1"], "named twice", id="seed-twice"),
    pytest.param(["--models", "sv", "--seeds", "0", "--amp", "--no-mixed-precision"], "--amp", id="amp-and-fp32"),
    pytest.param(["--models", "sv", "--seeds", "0", "--epochs", "0"], "--epochs", id="zero-epochs"),
])
def test_bad_group_flags_give_one_error_line(toy_store, tmp_path, extra, needle, capsys):
    """Each bad flag exits 2 with one ``error:`` line naming it, and writes nothing."""
    argv = ["train-group", "--data", str(toy_store), "--out-dir", str(tmp_path / "run"), "--device", "cpu",
            "--no-progress", *extra]
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    assert needle in _assert_one_error_line(capsys)
    assert not (tmp_path / "run").exists()


def test_cli_group_writes_each_runs_outputs(toy_store, tmp_path, capsys):
    """``learn train-group`` writes OUT_DIR/seedS/classifiers/MODEL.pt with the sidecar, log and curve of
    ``learn train``, and a second call skips the finished runs."""
    argv = ["train-group", "--models", "sv,gmvatr", "--seeds", "0,2", "--data", str(toy_store), "--out-dir",
            str(tmp_path), "--device", "cpu", "--no-progress", "--epochs", "1", "--batch-size", "8",
            "--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1"]
    assert main(argv) == 0
    for seed in (0, 2):
        for kind in ("sv", "gmvatr"):
            path = tmp_path / f"seed{seed}" / "classifiers" / f"{kind}.pt"
            sidecar = json.loads(path.with_suffix(".json").read_text())
            assert sidecar["seed"] == seed and sidecar["model_config"]["kind"] == kind
            assert path.with_name(f"{kind}.train-log.csv").exists()
    capsys.readouterr()
    assert main(argv) == 0
    assert capsys.readouterr().out.count("skipped") == 4


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("overrides", [
    pytest.param({}, id="fp16"),
    pytest.param({"autocast_dtype": "bfloat16"}, id="bf16"),
    pytest.param({"autocast_dtype": "bfloat16", "channels_last": True}, id="bf16-channels-last"),
    pytest.param({"mixed_precision": False}, id="fp32"),
])
def test_group_on_cuda_in_each_precision(toy_store, tmp_path, overrides):
    """On CUDA (split resident in device memory) a 2-model group trains in each precision and writes
    finite accuracies; the sidecar records whether mixed precision ran."""
    configs = [_config(toy_store, tmp_path / f"{kind}.pt", kind, 0, device="cuda", **overrides)
               for kind in ("gmvatr-avg", "sv")]
    for path in train_group(configs):
        sidecar = json.loads(path.with_suffix(".json").read_text())
        assert 0.0 <= sidecar["val_accuracy"] <= 1.0
        assert sidecar["mixed_precision"] == overrides.get("mixed_precision", True)
        assert sidecar["training_config"]["autocast_dtype"] == overrides.get("autocast_dtype", "float16")


def test_resident_split_gives_the_loaders_batches_and_features(toy_store):
    """The device-resident split yields the DataLoader's targets for the same positions, and the
    validation features encoded from it equal encode_dataset's bit for bit."""
    from learn.classifiers.evaluate import encode_dataset
    from learn.classifiers.train import _encode_split, load_splits, prepare_run

    cfg = _config(toy_store, "unused.pt", "gmvatr-avg", 0)
    splits = load_splits(cfg)
    run = prepare_run(cfg, splits)
    positions = torch.tensor([3, 0, 5])
    resident = splits.resident.batch(positions)
    for field, value in resident._asdict().items():
        loaded = torch.stack([getattr(splits.train_set[int(p)], field) for p in positions])
        assert torch.equal(value, loaded), field
    ours = _encode_split(run.model, splits.val_set, splits.resident_val, run.device, 4)
    theirs = encode_dataset(run.model, splits.val_set, device=run.device, batch_size=4)
    for a, b in zip(ours, theirs):
        assert torch.equal(a, b)
