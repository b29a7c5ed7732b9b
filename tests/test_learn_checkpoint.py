"""Tests of checkpoints (round trip, corruption, mismatch) and encoder weight loading."""

from __future__ import annotations

import json

import pytest
import torch
from torchvision.models import resnet50

from learn.classifiers.checkpoint import load_checkpoint, round_to_saved_precision, save_checkpoint, sidecar_path
from learn.core.config import EncoderConfig, ModelConfig
from learn.classifiers.encoder import ViewEncoder, load_encoder_weights
from learn.core.errors import CheckpointError
from learn.classifiers.factory import build_model
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_models import TINY_ENCODER, random_view_sets, tiny_model


def _outputs(model):
    features, angles, batch, _ = random_view_sets(5, model.feature_dim, seed=11)
    images = torch.rand(batch.shape[0], 1, 32, 32, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        return model(images, angles, batch)


@pytest.mark.parametrize("kind", ["gmvatr-avg", "imvp"])
def test_round_trip_float32_is_exact(tmp_path, kind):
    """A float32 checkpoint reloads to identical outputs and keeps its provenance."""
    model = tiny_model(kind)
    path = save_checkpoint(model, tmp_path / "m.pt", provenance={"seed": 7, "val_accuracy": 0.5}, dtype="float32")
    loaded = load_checkpoint(path)
    assert loaded.sidecar["seed"] == 7 and loaded.sidecar["weights_dtype"] == "float32"
    torch.testing.assert_close(_outputs(loaded.model), _outputs(model), atol=0, rtol=0)


def test_round_trip_float16_matches_rounded_model(tmp_path):
    """A float16 checkpoint reloads to exactly the model rounded to float16, and is smaller."""
    model = tiny_model("gmvatr-avg")
    half = save_checkpoint(model, tmp_path / "half.pt", provenance={}, dtype="float16")
    full = save_checkpoint(model, tmp_path / "full.pt", provenance={}, dtype="float32")
    assert half.stat().st_size < full.stat().st_size
    round_to_saved_precision(model, "float16")
    torch.testing.assert_close(_outputs(load_checkpoint(half).model), _outputs(model), atol=0, rtol=0)


def test_imvp_cpts_stay_float32(tmp_path):
    """IMVP's Bayes-net CPTs are saved at full precision even in a float16 checkpoint."""
    model = tiny_model("imvp")
    loaded = load_checkpoint(save_checkpoint(model, tmp_path / "imvp.pt", provenance={}, dtype="float16")).model
    torch.testing.assert_close(loaded.shape_cpt, model.shape_cpt, atol=0, rtol=0)
    assert bool(loaded.bayes_fitted)


def test_sidecar_json_is_also_accepted(tmp_path):
    """The sidecar path loads the same checkpoint."""
    path = save_checkpoint(tiny_model("sv"), tmp_path / "sv.pt", provenance={}, dtype="float32")
    assert load_checkpoint(sidecar_path(path)).path == path


def _one_line(exc: pytest.ExceptionInfo) -> str:
    message = str(exc.value)
    assert "\n" not in message
    return message


def test_corrupted_weights_are_rejected(tmp_path):
    """Changing one byte of the weights fails the hash check with a one-line message."""
    path = save_checkpoint(tiny_model("sv"), tmp_path / "sv.pt", provenance={}, dtype="float32")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert "corrupted" in _one_line(exc) and "sv.pt" in str(exc.value)


def test_missing_sidecar_and_missing_weights_are_rejected(tmp_path):
    """A checkpoint without its sidecar, or a sidecar without weights, is refused."""
    path = save_checkpoint(tiny_model("sv"), tmp_path / "sv.pt", provenance={}, dtype="float32")
    sidecar = sidecar_path(path)
    text = sidecar.read_text()
    sidecar.unlink()
    with pytest.raises(CheckpointError, match="sidecar .* not found"):
        load_checkpoint(path)
    sidecar.write_text(text)
    path.unlink()
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(path)


def test_mismatched_sidecar_config_is_rejected(tmp_path):
    """A sidecar whose model config disagrees with the weights' is refused."""
    path = save_checkpoint(tiny_model("gmvatr"), tmp_path / "g.pt", provenance={}, dtype="float32")
    sidecar = json.loads(sidecar_path(path).read_text())
    sidecar["model_config"]["kind"] = "view-gcn"
    sidecar_path(path).write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert "does not match its sidecar" in _one_line(exc)


def test_weights_of_another_architecture_are_rejected(tmp_path):
    """A consistent pair of files whose weights do not fit the named model is refused."""
    donor = build_model(ModelConfig(kind="sv", encoder=EncoderConfig(stage_widths=(4, 8, 8, 16),
                                                                      stage_blocks=(1, 1, 1, 1))))
    path = save_checkpoint(donor, tmp_path / "x.pt", provenance={}, dtype="float32")
    payload = torch.load(path, weights_only=True)
    payload["model_config"]["encoder"]["stage_widths"] = list(TINY_ENCODER.stage_widths)
    torch.save(payload, path)
    from learn.classifiers.checkpoint import file_sha256

    sidecar = json.loads(sidecar_path(path).read_text())
    sidecar["model_config"] = payload["model_config"]
    sidecar["weights_sha256"] = file_sha256(path)
    sidecar_path(path).write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert "does not match a sv model" in _one_line(exc)


def test_not_a_checkpoint_is_rejected(tmp_path):
    """A file that is not a torch checkpoint gives a clear error, not a traceback."""
    path = save_checkpoint(tiny_model("sv"), tmp_path / "sv.pt", provenance={}, dtype="float32")
    path.write_bytes(b"not a checkpoint")
    from learn.classifiers.checkpoint import file_sha256

    sidecar = json.loads(sidecar_path(path).read_text())
    sidecar["weights_sha256"] = file_sha256(path)
    sidecar_path(path).write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(path)


def test_imagenet_style_resnet50_weights_load_into_one_channel_encoder(tmp_path):
    """A torchvision ResNet-50 state dict (3-channel conv1, fc) loads; conv1 is summed over RGB."""
    source = resnet50(weights=None).state_dict()
    path = tmp_path / "resnet50.pth"
    torch.save(source, path)
    encoder = ViewEncoder(EncoderConfig(arch="resnet50"))
    load_encoder_weights(encoder, path)
    torch.testing.assert_close(encoder.backbone.conv1.weight, source["conv1.weight"].sum(1, keepdim=True))
    torch.testing.assert_close(encoder.backbone.layer4[2].conv3.weight, source["layer4.2.conv3.weight"])


def test_encoder_weights_from_a_learn_checkpoint(tmp_path):
    """The encoder of a learn checkpoint initialises another model's encoder."""
    donor = tiny_model("sv", seed=1)
    path = save_checkpoint(donor, tmp_path / "sv.pt", provenance={}, dtype="float32")
    receiver = tiny_model("gmvatr-avg", seed=2)
    load_encoder_weights(receiver.encoder, path)
    torch.testing.assert_close(receiver.encoder.backbone.conv1.weight, donor.encoder.backbone.conv1.weight)


def test_mismatched_encoder_weights_are_rejected(tmp_path):
    """ResNet-50 weights do not fit the compact encoder: one-line CheckpointError."""
    path = tmp_path / "resnet50.pth"
    torch.save(resnet50(weights=None).state_dict(), path)
    with pytest.raises(CheckpointError) as exc:
        load_encoder_weights(ViewEncoder(TINY_ENCODER), path)
    assert "do not fit encoder arch=compact" in _one_line(exc)
    with pytest.raises(CheckpointError, match="not found"):
        load_encoder_weights(ViewEncoder(TINY_ENCODER), tmp_path / "none.pth")
