"""Tests of the training loop: the loss falls on a learnable problem, runs are reproducible, and a
run writes its checkpoint, provenance, log and curve."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from torch.utils.data import DataLoader

from learn.dataset.augment import SubsetPlan
from learn.classifiers.checkpoint import load_checkpoint
from learn.core.config import AugmentConfig, ModelConfig, TrainConfig
from learn.dataset.store import ViewStackDataset
from sonarsim.core.errors import ConfigError
from learn.classifiers.train import batch_loss, train
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_models import KINDS, TINY_ENCODER, tiny_model


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory):
    return make_toy_store(tmp_path_factory.mktemp("train") / "toy.zarr", target_count=30)


@pytest.mark.parametrize("kind", KINDS)
def test_short_training_lowers_the_loss(toy_store, kind):
    """Thirty AdamW steps on one toy batch lower every model's training loss by a clear margin."""
    model = tiny_model(kind, seed=0).train()
    stack = next(iter(DataLoader(ViewStackDataset(toy_store, "train"), batch_size=10, shuffle=False)))
    plan = SubsetPlan(6)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2)
    generator = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(30):
        features = model.encode(stack.images.flatten(0, 1)).view(10, 6, -1)
        loss = batch_loss(model, stack, features, plan, generator=generator)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss))
    assert losses[-1] < 0.7 * losses[0], losses


def _config(store, out, kind="gmvatr-avg", **overrides):
    values = dict(data_path=str(store), out_path=str(out), model=ModelConfig(kind=kind, encoder=TINY_ENCODER),
                  augment=AugmentConfig(), epochs=2, batch_size=8, seed=3, device="cpu", progress=False)
    values.update(overrides)
    return TrainConfig(**values)


def test_training_run_writes_checkpoint_log_and_curve(toy_store, tmp_path):
    """A two-epoch run writes weights, a sidecar with provenance, a two-row log and a PNG curve."""
    path = train(_config(toy_store, tmp_path / "run" / "gmvatr-avg.pt"))
    sidecar = json.loads(path.with_suffix(".json").read_text())
    for key in ("model_config", "training_config", "dataset", "seed", "commit", "device", "epochs",
                "best_epoch", "val_accuracy", "test_accuracy", "weights_sha256"):
        assert key in sidecar, key
    assert sidecar["seed"] == 3 and sidecar["epochs"] == 2 and sidecar["device"] == "cpu"
    assert sidecar["dataset"]["seed"] == 0 and sidecar["dataset"]["split_sizes"] == {"train": 18, "val": 6, "test": 6}
    assert 0.0 <= sidecar["test_accuracy"] <= 1.0
    with open(path.with_name("gmvatr-avg.train-log.csv")) as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert all(float(r["train_loss"]) > 0 for r in rows)
    assert path.with_name("gmvatr-avg.train-curve.png").stat().st_size > 1000
    assert load_checkpoint(path).model.config.view_count == 6


def test_same_seed_gives_the_same_weights(toy_store, tmp_path):
    """Two runs with one seed on the CPU produce byte-identical checkpoints' weights."""
    first = train(_config(toy_store, tmp_path / "a.pt", kind="gmvatr", epochs=1, max_targets=8))
    second = train(_config(toy_store, tmp_path / "b.pt", kind="gmvatr", epochs=1, max_targets=8))
    hashes = [json.loads(p.with_suffix(".json").read_text())["weights_sha256"] for p in (first, second)]
    assert hashes[0] == hashes[1]


def test_time_limit_stops_after_the_epoch_that_passes_it(toy_store, tmp_path):
    """With a time limit far below one epoch's time, a five-epoch run stops after epoch 1, still
    writes a loadable checkpoint and records that one epoch ran."""
    path = train(_config(toy_store, tmp_path / "short.pt", epochs=5, max_targets=8, time_limit_s=1e-6))
    sidecar = json.loads(path.with_suffix(".json").read_text())
    assert sidecar["epochs"] == 5 and sidecar["epochs_run"] == 1 and sidecar["best_epoch"] == 1
    assert load_checkpoint(path).model.config.view_count == 6
    with pytest.raises(ConfigError):
        _config(toy_store, tmp_path / "bad.pt", time_limit_s=0.0)


def test_imvp_training_fits_the_bayes_net(toy_store, tmp_path):
    """After an IMVP run the checkpoint holds fitted CPTs with the store's aspect bins."""
    path = train(_config(toy_store, tmp_path / "imvp.pt", kind="imvp", epochs=1))
    model = load_checkpoint(path).model
    assert bool(model.bayes_fitted) and model.config.aspect_bins == 6
    torch.testing.assert_close(model.shape_cpt.sum(-1), torch.ones(5, 6))


def test_imvp_without_yaw_drops_the_aspect(tmp_path):
    """A store without yaw gives IMVP a single aspect state."""
    store = make_toy_store(tmp_path / "noyaw.zarr", target_count=15, with_yaw=False)
    path = train(_config(store, tmp_path / "imvp.pt", kind="imvp", epochs=1))
    assert load_checkpoint(path).model.config.aspect_bins == 1


def test_balanced_class_weights_equalise_the_classes():
    """N / (C n_c): each present class's total weight is N / C, a class with no labels weighs 0, and
    with every class present the mean weight over the labels is 1."""
    import numpy as np

    from learn.classifiers.train import balanced_class_weights
    labels = np.array([0] * 6 + [1] * 3 + [3] * 1)
    weights = balanced_class_weights(labels, 4).numpy()
    assert weights.tolist() == pytest.approx([10 / 24, 10 / 12, 0.0, 10 / 4])
    totals = [weights[c] * (labels == c).sum() for c in (0, 1, 3)]
    assert totals == pytest.approx([2.5, 2.5, 2.5])
    full = np.array([0] * 5 + [1] * 2 + [2] * 1)
    assert balanced_class_weights(full, 3).numpy()[full].mean() == pytest.approx(1.0)


@pytest.mark.parametrize("kind", KINDS)
def test_class_weights_scale_each_targets_loss(toy_store, kind):
    """The weighted loss is linear in the class weights: weights of 1 give the unweighted loss,
    weights of 2 twice it, and the losses with one class's indicator and with the others' add up
    to the unweighted loss; a class absent from the batch contributes 0."""
    model = tiny_model(kind, seed=0).eval()
    stack = next(iter(DataLoader(ViewStackDataset(toy_store, "train"), batch_size=10, shuffle=False)))
    plan = SubsetPlan(6)
    with torch.no_grad():
        features = model.encode(stack.images.flatten(0, 1)).view(10, 6, -1)

    def loss(weight):
        return float(batch_loss(model, stack, features, plan, shuffle_order=False, class_weight=weight))

    classes = int(stack.label.max()) + 2  # one class more than the batch holds
    plain = loss(None)
    assert loss(torch.ones(classes)) == pytest.approx(plain, rel=1e-6)
    assert loss(torch.full((classes,), 2.0)) == pytest.approx(2 * plain, rel=1e-6)
    only = torch.zeros(classes)
    only[int(stack.label[0])] = 1.0
    assert 0.0 < loss(only) < plain
    assert loss(only) + loss(1.0 - only) == pytest.approx(plain, rel=1e-5)
    absent = torch.zeros(classes)
    absent[-1] = 1.0
    assert loss(absent) == 0.0
