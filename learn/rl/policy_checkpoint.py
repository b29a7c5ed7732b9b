"""V-QF policy checkpoints: the network's weights and a sidecar with provenance.

The classifiers' checkpoint format (:mod:`learn.classifiers.checkpoint`) with ``network_config``
for ``model_config``, float32 weights and format ``learn.vqf/1``; the same sidecar checks and
hash verification.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path
from typing import Any, NamedTuple

import torch

from sonarsim.core.atomic import atomic_write_files

from learn.classifiers.checkpoint import (
    check_sidecar_fields,
    load_sidecar_json,
    load_verified_payload,
    refuse_non_finite,
    sidecar_path,
)
from learn.core.errors import CheckpointError
from learn.rl.vqf import QNetworkConfig, ViewQNetwork

__all__ = ["POLICY_FORMAT", "LoadedPolicy", "load_policy_checkpoint", "save_policy_checkpoint"]

POLICY_FORMAT = "learn.vqf/1"
"""Format tag of V-QF checkpoints (weights and sidecar)."""


class LoadedPolicy(NamedTuple):
    """A loaded, verified V-QF checkpoint."""

    network: ViewQNetwork
    """, eval mode, on the requested device"""
    sidecar: dict[str, Any]
    """provenance"""
    path: Path
    """the weights file"""


def save_policy_checkpoint(network: ViewQNetwork, path: str | Path, *, provenance: dict[str, Any]) -> Path:
    """Write ``path`` (float32 weights) and its sidecar ``NAME.json`` with the weights' sha256.

    Args:
        network: the Q-network.
        path: weights file (.pt); parent folders are created.
        provenance: JSON-ready facts for the sidecar.

    Returns:
        The weights path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    network_config = dataclasses.asdict(network.config)
    state = {k: v.detach().cpu().float().clone() for k, v in network.state_dict().items()}
    refuse_non_finite(state, path)
    buffer = io.BytesIO()  # through a buffer: the bytes (and hash) do not depend on the file name
    torch.save({"format": POLICY_FORMAT, "network_config": network_config, "state_dict": state}, buffer)
    weights = buffer.getvalue()
    sidecar = {"format": POLICY_FORMAT, "weights_file": path.name, "weights_sha256": hashlib.sha256(weights).hexdigest(),
               "weights_bytes": len(weights), **provenance, "network_config": network_config}
    text = json.dumps(sidecar, indent=2, default=str) + "\n"
    atomic_write_files({path: weights, sidecar_path(path): text.encode()})  # the pair changes together
    return path


def load_policy_checkpoint(path: str | Path, *, device: torch.device | str = "cpu") -> LoadedPolicy:
    """Load and verify a V-QF checkpoint (weights ``NAME.pt`` or sidecar ``NAME.json``).

    Raises:
        CheckpointError: missing files, wrong format, a weights hash that does not match the
            sidecar (corrupted or replaced), or weights that do not fit the network.
    """
    path = Path(path)
    side, sidecar = load_sidecar_json(path, what="policy", kind="a V-QF checkpoint")
    if not isinstance(sidecar, dict) or sidecar.get("format") != POLICY_FORMAT:
        found = sidecar.get("format") if isinstance(sidecar, dict) else None
        hint = " (that is a classifier checkpoint; pass a V-QF policy)" if found == "learn.checkpoint/1" else ""
        raise CheckpointError(f"{side} is not a {POLICY_FORMAT} policy sidecar{hint}")
    check_sidecar_fields(side, sidecar, {"weights_file": str, "weights_sha256": str, "network_config": dict})
    weights = side.with_name(sidecar["weights_file"]) if path.suffix == ".json" else path
    payload = load_verified_payload(weights, sidecar, what="policy", file_format=POLICY_FORMAT)
    if payload.get("network_config") != sidecar.get("network_config"):
        raise CheckpointError(f"policy {weights}: network config in the weights does not match its sidecar")
    try:
        network = ViewQNetwork(QNetworkConfig(**payload["network_config"]))
        network.load_state_dict(payload["state_dict"], strict=True)
    except (TypeError, RuntimeError, KeyError) as exc:
        raise CheckpointError(f"policy {weights} does not fit a V-QF network ({type(exc).__name__})") from None
    return LoadedPolicy(network.to(device).eval(), sidecar, weights)
