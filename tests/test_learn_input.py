"""The classifier's input (dB against the noise-equivalent level), the shadow/highlight ablation and
the seeded train subset of a training-set-size curve.

The rendered store is small (10 targets x 2 views of the default physical model, on the CPU) and
shared by the tests of this module.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from learn.analysis.ablate import CONDITIONS, LABEL_HIGHLIGHT, LABEL_SEABED, LABEL_SHADOW, _ablated_batch, replace_with_seabed
from learn.classifiers.checkpoint import load_checkpoint, save_checkpoint
from learn.core.config import EncoderConfig, ModelConfig, config_to_dict
from learn.dataset.store import ViewStackDataset, open_store, split_indices
from learn.classifiers.encoder import SonarInputNorm
from learn.classifiers.factory import build_model
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rendered_store(tmp_path_factory) -> Path:
    """10 targets x 2 views of the default dataset (physical preset, 'physical-2'), seed 3."""
    from sonarsim.cli import main

    out = tmp_path_factory.mktemp("rendered") / "store"
    assert main(["dataset", "--out", str(out), "--targets", "10", "--views", "2", "--seed", "3", "--device", "cpu",
                 "--no-progress"]) == 0
    return out


def store_arrays(store: Path):
    group = open_store(store)
    return np.asarray(group["images"][:], dtype=np.float32), np.asarray(group["labels"][:])


# -- the input transform ------------------------------------------------------------------------------


def test_new_encoders_see_db_and_record_it():
    """New encoder configs default to 'db', write it into their dict and read it back; an old dict
    (log_intensity, no input_transform) reads as log1p or linear."""
    config = EncoderConfig()
    assert config.input_transform == "db"
    data = config_to_dict(config)
    assert data["input_transform"] == "db" and EncoderConfig.from_dict(data) == config
    old = {k: v for k, v in data.items() if k not in ("input_transform", "input_floor_db")}
    assert EncoderConfig.from_dict({**old, "log_intensity": True}).input_transform == "log1p"
    assert EncoderConfig.from_dict({**old, "log_intensity": False}).input_transform == "linear"


def test_db_transform_is_ten_log_ten_over_the_floor_standardised():
    """z = 10 log10(x + floor); the output is z standardised per image; a gain is removed exactly
    where the floor's share is negligible."""
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.exponential(0.03, size=(2, 1, 16, 16)), dtype=torch.float32)
    norm = SonarInputNorm("db", floor_db=-46.0, eps=0.0)
    z = 10.0 * np.log10(x.numpy().astype(np.float64) + 10 ** -4.6)
    expected = (z - z.mean(axis=(-2, -1), keepdims=True)) / z.std(axis=(-2, -1), keepdims=True)
    np.testing.assert_allclose(norm(x).numpy(), expected, atol=1e-4)
    bright = x.clamp_min(0.01)  # far above the floor: a gain of 100 changes nothing
    np.testing.assert_allclose(norm(100.0 * bright).numpy(), norm(bright).numpy(), atol=5e-3)


# Features of the shipped encoders on the views of ``_probe_views``, recorded when the registered
# study's checkpoints were shipped (commit cd4ccf7): the first four features of view 0 and the sum.
# (The last round's log1p checkpoints, whose configs lack input_transform, are pinned by the config
# test above: such a config reads as log1p.)
SHIPPED_FEATURES = {
    "sv": ([0.13398, 0.05968, 0.227, 1.01165], 157.32),
    "gmvatr-avg": ([0.65915, 0.16617, 0.1672, 0.26108], 82.541),
}


def _probe_views() -> torch.Tensor:
    """Three seeded sonar-like views: speckled seabed, a shadow at the noise floor, a highlight."""
    rng = np.random.default_rng(46)
    x = rng.exponential(0.03, size=(3, 1, 120, 120))
    x[:, :, 50:70, 70:110] = rng.exponential(3e-5, size=(3, 1, 20, 40))
    x[:, :, 50:70, 55:70] = rng.exponential(10.0, size=(3, 1, 20, 15))
    return torch.tensor(x, dtype=torch.float32)


@pytest.mark.parametrize("kind", list(SHIPPED_FEATURES))
def test_shipped_checkpoints_see_db_and_keep_their_features(kind):
    """The shipped checkpoints were trained on the dB input, record it, and give the features they
    gave when they were shipped (a change of the encoder's code would move them)."""
    model = load_checkpoint(REPO_ROOT / "assets" / "classifiers" / f"{kind}.pt").model
    assert model.config.encoder.input_transform == "db"
    with torch.no_grad():
        features = model.encoder(_probe_views()).double()
    first, total = SHIPPED_FEATURES[kind]
    np.testing.assert_allclose(features[0, :4].numpy(), first, atol=2e-5)
    assert float(features.sum()) == pytest.approx(total, abs=1e-3)


def shadow_steps(images: np.ndarray, labels: np.ndarray, transform: str, min_shadow_px: int = 50) -> list[float]:
    """(mean seabed - mean shadow) / std of the standardised input, for each view with a shadow."""
    norm = SonarInputNorm(transform)
    flat_images = images.reshape(-1, 1, *images.shape[-2:])
    y = norm(torch.tensor(flat_images)).numpy()[:, 0]
    steps = []
    for view, lab in zip(y, labels.reshape(-1, *labels.shape[-2:])):
        if (lab == LABEL_SHADOW).sum() >= min_shadow_px and (lab == LABEL_SEABED).any():
            steps.append(float((view[lab == LABEL_SEABED].mean() - view[lab == LABEL_SHADOW].mean()) / view.std()))
    return steps


def test_shadows_stand_out_in_the_db_input(rendered_store):
    """On rendered views, the standardised dB input puts every shadow at least 1 standard deviation
    below the seabed (store labels: 0 seabed, 2 shadow); log1p, the last round's input, leaves it below 1."""
    images, labels = store_arrays(rendered_store)
    db = shadow_steps(images, labels, "db")
    assert len(db) >= 5 and min(db) >= 1.0
    assert max(shadow_steps(images, labels, "log1p")) < 1.0


# -- the ablation ---------------------------------------------------------------------------------------


def test_replacement_draws_from_the_images_own_seabed(rendered_store):
    """Replaced shadow (highlight) pixels all take values of that image's seabed pixels, and a large
    replaced region reads at the seabed's median; every other pixel is untouched; the draws are seeded."""
    images, labels = store_arrays(rendered_store)
    checked = 0
    for label in (LABEL_SHADOW, LABEL_HIGHLIGHT):
        for image, lab in zip(images.reshape(-1, 120, 120), labels.reshape(-1, 120, 120)):
            mask = lab == label
            if not mask.any():
                continue
            out, ok = replace_with_seabed(image, lab, label, np.random.default_rng(5))
            assert ok
            seabed_values = set(image[lab == LABEL_SEABED].tolist())
            assert set(out[mask].tolist()) <= seabed_values
            if mask.sum() >= 100:  # the replaced region now reads like the seabed (medians: heavy tails)
                ratio_db = 10 * np.log10(np.median(out[mask]) / np.median(image[lab == LABEL_SEABED]))
                assert abs(ratio_db) < 3.0  # shadows sat about 25 dB below, highlights 15 dB above
            np.testing.assert_array_equal(out[~mask], image[~mask])
            again, _ = replace_with_seabed(image, lab, label, np.random.default_rng(5))
            np.testing.assert_array_equal(out, again)
            checked += 1
    assert checked >= 10


def test_ablated_batches_hold_no_shadow_or_highlight_values(rendered_store):
    """The batches the report classifies: per view, the replaced pixels' values are seabed values,
    and a view's draws do not depend on the other views of its batch."""
    images, labels = store_arrays(rendered_store)
    indices = np.arange(images.shape[0])
    for label in (LABEL_SHADOW, LABEL_HIGHLIGHT):
        out, missing = _ablated_batch(images, labels, indices, label, seed=0)
        assert missing == 0
        for n in range(images.shape[0]):
            for k in range(images.shape[1]):
                mask = labels[n, k] == label
                assert set(out[n, k][mask].tolist()) <= set(images[n, k][labels[n, k] == LABEL_SEABED].tolist())
        alone, _ = _ablated_batch(images[3:4], labels[3:4], indices[3:4], label, seed=0)
        np.testing.assert_array_equal(alone[0], out[3])


def test_ablate_command_writes_the_report(rendered_store, tmp_path):
    """`learn ablate` on a tiny model: every condition's accuracies in [0, 1], costs as their
    differences, the split's replaced pixel counts, the checkpoint's input transform and provenance."""
    from learn.cli.main import main

    model = build_model(ModelConfig(kind="gmvatr-avg", view_count=2, aspect_bins=1,
                                    encoder=EncoderConfig(stage_widths=(4, 8, 8, 8), stage_blocks=(1, 1, 1, 1))))
    ckpt = save_checkpoint(model, tmp_path / "tiny.pt", provenance={}, dtype="float32")
    out = tmp_path / "ablation.json"
    assert main(["ablate", "--checkpoint", str(ckpt), "--data", str(rendered_store), "--split", "train", "--out", str(out),
                 "--device", "cpu", "--no-progress"]) == 0
    report = json.loads(out.read_text())
    assert set(report["conditions"]) == set(CONDITIONS)
    for values in report["conditions"].values():
        assert 0.0 <= values["single_view_accuracy"] <= 1.0 and 0.0 <= values["all_views_accuracy"] <= 1.0
    as_is = report["conditions"]["as_is"]["single_view_accuracy"]
    assert report["shadow_cost"] == pytest.approx(as_is - report["conditions"]["shadow_replaced"]["single_view_accuracy"])
    assert report["highlight_cost"] == pytest.approx(as_is - report["conditions"]["highlight_replaced"]["single_view_accuracy"])
    group = open_store(rendered_store)
    train = split_indices(group, "train")
    labels = np.asarray(group["labels"][:])[train]
    assert report["target_count"] == len(train)
    assert report["replaced_pixels"] == {"shadow": int((labels == LABEL_SHADOW).sum()),
                                         "highlight": int((labels == LABEL_HIGHLIGHT).sum())}
    assert report["checkpoint"]["input_transform"] == "db"
    assert "commit" in report and "argv" in report


# -- the training-set-size curve ----------------------------------------------------------------------


def test_train_subsets_are_seeded_and_nested(rendered_store):
    """--train-targets N keeps N targets of the split, the same for the same seed, each smaller
    subset inside the larger; too many is refused naming the field."""
    from learn.core.errors import DatasetError

    full = ViewStackDataset(rendered_store, "train").indices
    three = ViewStackDataset(rendered_store, "train", subset_targets=3, subset_seed=1).indices
    five = ViewStackDataset(rendered_store, "train", subset_targets=5, subset_seed=1).indices
    assert len(three) == 3 and len(five) == 5 and set(three) <= set(five) <= set(full)
    np.testing.assert_array_equal(three, ViewStackDataset(rendered_store, "train", subset_targets=3, subset_seed=1).indices)
    with pytest.raises(DatasetError, match="train_targets"):
        ViewStackDataset(rendered_store, "train", subset_targets=len(full) + 1)


def test_ablate_refuses_a_store_without_pixel_labels(tmp_path, capsys):
    """A store without the per-pixel labels array: one `error:` line naming it, exit 2."""
    import shutil

    from learn.cli.main import main
    from test_learn_data import make_toy_store

    store = make_toy_store(tmp_path / "toy.zarr", view_count=2)
    shutil.rmtree(store / "labels")
    model = build_model(ModelConfig(kind="sv", view_count=2, aspect_bins=1,
                                    encoder=EncoderConfig(stage_widths=(4, 8, 8, 8), stage_blocks=(1, 1, 1, 1))))
    ckpt = save_checkpoint(model, tmp_path / "tiny.pt", provenance={}, dtype="float32")
    assert main(["ablate", "--checkpoint", str(ckpt), "--data", str(store), "--out", str(tmp_path / "a.json"),
                 "--device", "cpu", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "no per-pixel labels" in err[0]
    assert not (tmp_path / "a.json").exists()
