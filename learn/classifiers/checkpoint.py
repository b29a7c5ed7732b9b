"""Classifier checkpoints with provenance, and the format family the V-QF policies' share.

A checkpoint is two files (a V-QF policy's likewise, with ``network_config`` for ``model_config``,
float32 weights and format ``learn.vqf/1``: :mod:`learn.rl.policy_checkpoint`, which reuses the
sidecar and verification helpers here):

- ``NAME.pt``: ``torch.save`` of ``{"format", "model_config", "state_dict"}``; floating
  parameters and batch-norm statistics optionally in float16 (other buffers, such as the IMVP
  CPTs, stay float32).
- ``NAME.json`` (the sidecar): format, weights file name and its SHA-256, weights dtype, model
  config, and whatever provenance the trainer adds (dataset attributes and config, seeds, commit,
  device, epochs, validation and test accuracy, ...).

:func:`load_checkpoint` checks the hash, the format, that the embedded and sidecar model configs
agree and that the weights fit the model; any failure raises :class:`CheckpointError` with one
line naming the file and the problem.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import torch

from sonarsim.core.atomic import atomic_write_files
from sonarsim.core.provenance import git_commit

from learn.core.config import ModelConfig, config_to_dict
from learn.core.errors import CheckpointError
from sonarsim.core.errors import ConfigError
from learn.classifiers.factory import build_model
from learn.classifiers.interface import MultiViewClassifier

__all__ = [
    "CHECKPOINT_COMPANIONS",
    "CHECKPOINT_FORMAT",
    "LoadedCheckpoint",
    "check_sidecar_fields",
    "device_description",
    "file_sha256",
    "git_commit",
    "load_checkpoint",
    "load_sidecar_json",
    "load_verified_payload",
    "read_sidecar",
    "refuse_non_finite",
    "round_to_saved_precision",
    "save_checkpoint",
    "sidecar_path",
]

CHECKPOINT_FORMAT = "learn.checkpoint/1"
"""Format tag in both files; bumped when the layout changes."""


class LoadedCheckpoint(NamedTuple):
    """A loaded, verified checkpoint."""

    model: MultiViewClassifier
    """the classifier in eval mode, float32, on the requested device"""
    sidecar: dict[str, Any]
    """the provenance JSON"""
    path: Path
    """the weights file"""


CHECKPOINT_COMPANIONS = (".json", ".train-log.csv", ".train-curve.png")
"""Endings of the files written beside a checkpoint's ``NAME.pt`` (``NAME`` + ending): sidecar,
training log, learning curve. Their names are checked before a run starts."""


def sidecar_path(weights_path: str | Path) -> Path:
    """The sidecar JSON beside a weights file (``NAME.pt`` -> ``NAME.json``)."""
    return Path(weights_path).with_suffix(".json")


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def device_description(device: torch.device | str) -> str:
    """The device and, for CUDA, the card's name, e.g. ``cuda:0 (NVIDIA H100 80GB HBM3)``."""
    device = torch.device(device)
    if device.type == "cuda" and torch.cuda.is_available():
        index = device.index if device.index is not None else torch.cuda.current_device()
        return f"cuda:{index} ({torch.cuda.get_device_name(index)})"
    return str(device)


def _saved_state(model: MultiViewClassifier, dtype: str) -> dict[str, torch.Tensor]:
    """State dict on the CPU with parameters and BN statistics in ``dtype``."""
    low_precision = {name for name, _ in model.named_parameters()}
    low_precision |= {name for name, _ in model.named_buffers() if ".running_" in name}
    target = torch.float16 if dtype == "float16" else torch.float32
    state = {}
    for name, tensor in model.state_dict().items():
        tensor = tensor.detach().cpu()
        if tensor.is_floating_point():
            tensor = tensor.to(target if name in low_precision else torch.float32)
        state[name] = tensor.clone()
    return state


def round_to_saved_precision(model: MultiViewClassifier, dtype: str) -> None:
    """Round the model's weights, in place, to what :func:`save_checkpoint` will store, so that
    accuracies measured afterwards are those of the saved file."""
    state = _saved_state(model, dtype)
    current = model.state_dict()
    model.load_state_dict({k: v.to(current[k].dtype) for k, v in state.items()})


def save_checkpoint(model: MultiViewClassifier, path: str | Path, *, provenance: dict[str, Any],
                    dtype: str = "float16") -> Path:
    """Write ``path`` (weights) and its sidecar JSON.

    Args:
        model: the classifier to save.
        path: weights file (.pt); parent folders are created.
        provenance: JSON-ready facts for the sidecar (dataset, seeds, commit, accuracies, ...).
        dtype: ``float16`` or ``float32`` for parameters and BN statistics.

    Returns:
        The weights path.
    """
    if dtype not in ("float16", "float32"):
        raise ConfigError(f"checkpoint dtype must be float16 or float32 (got {dtype})")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model_config = config_to_dict(model.config)
    state = _saved_state(model, dtype)
    refuse_non_finite(state, path)
    payload = {"format": CHECKPOINT_FORMAT, "model_config": model_config, "state_dict": state}
    # Serialised through a buffer so the archive's inner name does not depend on the file name:
    # the same weights then give the same bytes, and the same hash, wherever they are saved.
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    weights = buffer.getvalue()
    sidecar = {
        "format": CHECKPOINT_FORMAT,
        "weights_file": path.name,
        "weights_sha256": hashlib.sha256(weights).hexdigest(),
        "weights_bytes": len(weights),
        "weights_dtype": dtype,
        "model_config": model_config,
        **provenance,
    }
    text = json.dumps(sidecar, indent=2, sort_keys=False) + "\n"
    atomic_write_files({path: weights, sidecar_path(path): text.encode()})  # the pair changes together
    return path


def refuse_non_finite(state: dict[str, torch.Tensor], path: Path) -> None:
    """Refuse to save weights that hold NaN or infinity (a diverged training run).

    Raises:
        CheckpointError: naming the first such tensor and the fix.
    """
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"training diverged: {name} holds NaN or infinity, so {path} was not written; "
                                  "lower lr", fields=('lr',))


def finite_loss(value: float, where: str) -> float:
    """``value`` if it is finite; else a diverged run stops here, before it saves anything.

    Raises:
        CheckpointError: the loss is NaN or infinite (``where``: e.g. ``epoch 3``).
    """
    if not math.isfinite(value):
        raise CheckpointError(f"training diverged: the loss is {value} at {where}; lower lr", fields=('lr',))
    return value


def load_sidecar_json(path: str | Path, *, what: str, kind: str) -> tuple[Path, Any]:
    """Find and parse the JSON sidecar of a weights file (or the sidecar itself, for a .json).

    Args:
        what: the noun for messages ("checkpoint", "policy").
        kind: what a checkpoint of this sort is called in the not-found message.

    Returns:
        (sidecar path, parsed JSON); the caller checks its format.
    """
    from sonarsim.core.atomic import finish_interrupted

    path = Path(path)
    finish_interrupted(path.parent)  # a save killed between its renames: make the rest, the pair is the new one
    side = path if path.suffix == ".json" else sidecar_path(path)
    if not side.is_file():
        raise CheckpointError(f"{what} sidecar {side} not found; {kind} needs both NAME.pt and NAME.json")
    try:
        return side, json.loads(side.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{what} sidecar {side} is not valid JSON ({exc})") from None


def read_sidecar(path: str | Path) -> dict[str, Any]:
    """The sidecar of a weights file (or the sidecar itself when ``path`` is a .json)."""
    side, sidecar = load_sidecar_json(path, what="checkpoint", kind="a checkpoint")
    if not isinstance(sidecar, dict) or sidecar.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint sidecar {side} is not a {CHECKPOINT_FORMAT} sidecar")
    check_sidecar_fields(side, sidecar, {"weights_file": str, "weights_sha256": str, "model_config": dict})
    return sidecar


def check_sidecar_fields(side: Path, sidecar: dict[str, Any], types: dict[str, type]) -> None:
    """Refuse a sidecar whose fields have the wrong type, or whose ``weights_file`` is not a plain
    file name beside it (a path such as ``../../x`` is never followed).

    Raises:
        CheckpointError: naming the sidecar, the field and what it holds.
    """
    for key, kind in types.items():
        if not isinstance(sidecar.get(key), kind):
            raise CheckpointError(f"sidecar {side}: {key} must be a JSON {'object' if kind is dict else 'string'} "
                                  f"(got {sidecar.get(key)!r:.60}); write it again with the command that made it")
    name = sidecar.get("weights_file")
    if isinstance(name, str) and (name in ("", ".", "..") or Path(name).name != name or "\\" in name):
        raise CheckpointError(f"sidecar {side}: weights_file must be a file name in the sidecar's folder (got {name!r})")


def load_verified_payload(weights: Path, sidecar: dict[str, Any], *, what: str, file_format: str) -> dict[str, Any]:
    """Read a weights file after checking it against its sidecar's SHA-256 and its format tag.

    Args:
        weights: the weights file.
        sidecar: its provenance JSON, holding ``weights_sha256``.
        what: the noun for messages ("checkpoint", "policy").
        file_format: the ``format`` the payload must carry.

    Raises:
        CheckpointError: one line naming the file and the problem.
    """
    if not weights.is_file():
        raise CheckpointError(f"{what} weights {weights} not found")
    expected = sidecar.get("weights_sha256")
    actual = file_sha256(weights)
    if actual != expected:
        raise CheckpointError(f"{what} {weights} is corrupted or was replaced: its sha256 {actual[:12]}... "
                              f"does not match the sidecar's {str(expected)[:12]}...")
    try:
        payload = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{what} {weights} cannot be read ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != file_format:
        raise CheckpointError(f"{what} {weights} is not a {file_format} file")
    return payload


def load_checkpoint(path: str | Path, *, device: torch.device | str = "cpu") -> LoadedCheckpoint:
    """Load and verify a checkpoint.

    Args:
        path: the weights file (``NAME.pt``) or its sidecar (``NAME.json``).
        device: where to put the model.

    Returns:
        The model (eval mode, float32), its sidecar and the weights path.

    Raises:
        CheckpointError: missing files, hash mismatch (corrupted or replaced weights), unreadable
            weights, or weights and configs that do not match.
    """
    path = Path(path)
    sidecar = read_sidecar(path)
    weights = path.with_name(sidecar["weights_file"]) if path.suffix == ".json" else path
    payload = load_verified_payload(weights, sidecar, what="checkpoint", file_format=CHECKPOINT_FORMAT)
    if payload.get("model_config") != sidecar.get("model_config"):
        raise CheckpointError(f"checkpoint {weights}: model config in the weights does not match its sidecar")
    try:
        config = ModelConfig.from_dict(payload["model_config"])
    except ConfigError as exc:
        raise CheckpointError(f"checkpoint {weights}: {exc}") from None
    model = build_model(config)
    target = model.state_dict()
    state = payload.get("state_dict", {})
    missing = sorted(set(target) - set(state))
    unexpected = sorted(set(state) - set(target))
    wrong = sorted(k for k in set(target) & set(state) if target[k].shape != state[k].shape)
    if missing or unexpected or wrong:
        example = (missing or unexpected or wrong)[0]
        raise CheckpointError(f"checkpoint {weights} does not match a {config.kind.value} model: "
                              f"{len(missing)} missing, {len(unexpected)} unexpected, {len(wrong)} "
                              f"mis-shaped tensors (e.g. {example})")
    model.load_state_dict({k: v.to(target[k].dtype) for k, v in state.items()}, strict=True)
    model.to(device).eval()
    return LoadedCheckpoint(model, sidecar, weights)
