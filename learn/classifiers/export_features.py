"""Per-view encoder features and per-subset predictions for CPU-only survey evaluation.

``python -m learn export-features --checkpoint PATH --data DIR --split test --out FILE.npz``
encodes every view of every target of a split once and writes a compressed ``.npz`` from which
policies (V-QF, RAND1/2, EXH, the IMVP planner) and the survey evaluation run on a CPU without the
store or the CNN. Layout (N targets, K views, F features, C classes, Vb volume bins):

==================  ===============  ==============================================================
key                 dtype, shape     meaning
==================  ===============  ==============================================================
format              str              ``learn.features/1``
model_kind          str              ``gmvatr-avg``, ``gmvatr``, ``view-gcn``, ``sv`` or ``imvp``
checkpoint_sha256   str              SHA-256 of the checkpoint's weights file
sidecar_json        str              the checkpoint's sidecar (provenance), as JSON text
provenance_json     str              the export's own provenance record (``sonarsim.core.provenance``), as JSON text
split               str              split exported
class_names         str [C]          class names in label order
target_index        int64 [N]        index of each target in the store
classes             int64 [N]        true class
angles_rad          float32 [N, K]   view k's offset from the target's first contact [rad]
volume_m3           float32 [N]      target volume [m^3] (when the store has it)
aspect_deg          float32 [N, K]   target yaw minus view k's pass heading [deg] (when the store
                                     has yaw): the pose-aware chooser's knowledge
features            float16 [N,K,F]  encoder features (eval mode, no augmentation); give rows
                                     in capture order to ``classify_features``
subset_probs        float16 [N,2^K,C]  class probabilities of each view subset; row m is the
                                     subset whose bit k is set for slot k (row 0, the empty set,
                                     is NaN), views in ascending slot order
fusion              str              sv only: the fusion used for ``subset_probs``
view_probs          float16 [N,K,C]  sv: per-view class probabilities; imvp: shape head's
volume_probs        float16 [N,K,Vb] imvp: volume head's probabilities
shape_obs           int8 [N, K]      imvp: shape head argmax (the Bayes net's evidence)
volume_obs          int8 [N, K]      imvp: volume head argmax
class_prior ...     float32          imvp: the Bayes net's CPTs (``class_prior`` [C],
                                     ``volume_given_class`` [C,Vb], ``shape_cpt`` [C,A,C],
                                     ``volume_obs_cpt`` [Vb,A,Vb]); see :class:`learn.classifiers.imvp.IMVPBayesNet`
==================  ===============  ==============================================================

``subset_probs`` is exact for every model except GMVATR+AVG, whose output also depends on the
capture order; for that model, call ``classify_features`` on ``features`` in the order the views
were captured (:class:`learn.classifiers.frozen.FrozenClassifier` does it on a CPU in well under a
millisecond per view set).
"""

from __future__ import annotations

import json
import lzma
import sys
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sonarsim.core.atomic import atomic_write
from sonarsim.core.provenance import provenance_record

from learn.dataset.augment import enumerate_subsets, subset_mask
from learn.classifiers.checkpoint import load_checkpoint
from learn.core.config import ModelKind
from learn.dataset.store import ViewStackDataset
from sonarsim.core.errors import ConfigError
from learn.core.errors import DatasetError
from learn.classifiers.evaluate import classify_subsets, encode_dataset
from learn.core.runtime import resolve_device

__all__ = ["FEATURES_FORMAT", "encode_views", "export_features", "load_feature_table"]

FEATURES_FORMAT = "learn.features/1"
"""Format tag of the exported table."""


@torch.no_grad()
def encode_views(model, images: np.ndarray, device: torch.device, chunk: int = 512) -> np.ndarray:
    """Encoder features of single views (eval mode, no augmentation), as the tables hold them.

    Args:
        model: a classifier (its ``encode``, which applies its input transform).
        images: float32 [V, H, W] views in linear intensity (as the store holds them).
        device: where to run the encoder.
        chunk: views per encoder call.

    Returns:
        float32 [V, F].
    """
    out = []
    for start in range(0, len(images), chunk):
        block = torch.from_numpy(np.ascontiguousarray(images[start:start + chunk])).to(device).unsqueeze(1)
        out.append(model.encode(block).float().cpu().numpy())
    return np.concatenate(out)


def export_features(
    checkpoint: str | Path,
    data: str | Path,
    out: str | Path,
    *,
    split: str = "test",
    device: str | None = None,
    batch_size: int = 64,
    include_features: bool = True,
    include_subset_probs: bool = True,
    progress: bool = True,
) -> Path:
    """Write the feature table of one split (layout in the module docstring).

    Args:
        checkpoint: weights file or sidecar of a trained classifier.
        data: dataset store.
        out: ``.npz`` to write (parent folders are created).
        split: ``train``, ``val``, ``test`` or ``all``.
        device: where to run the encoder (None: cuda if available).
        batch_size: targets per encoder batch.
        include_features: write ``features`` (the largest array).
        include_subset_probs: write ``subset_probs``.
        progress: show a progress bar.

    Returns:
        The written path.
    """
    torch_device = resolve_device(device)
    loaded = load_checkpoint(checkpoint, device=torch_device)
    model, config = loaded.model, loaded.model.config
    dataset = ViewStackDataset(data, split, volume_bin_edges_m3=config.volume_bin_edges_m3,
                               aspect_bin_count=config.aspect_bins)
    if dataset.info.view_count != config.view_count:
        raise ConfigError(f"store {data} has {dataset.info.view_count} views, checkpoint expects {config.view_count}")
    encoded = encode_dataset(model, dataset, device=torch_device, batch_size=batch_size, progress=progress)
    target_count, view_count, _ = encoded.features.shape
    table: dict[str, Any] = {
        "format": np.array(FEATURES_FORMAT),
        "model_kind": np.array(config.kind.value),
        "checkpoint_sha256": np.array(str(loaded.sidecar.get("weights_sha256"))),
        "sidecar_json": np.array(json.dumps(loaded.sidecar)),
        "provenance_json": np.array(json.dumps(provenance_record(device=str(torch_device), argv=sys.argv))),
        "split": np.array(split),
        "class_names": np.array(list(dataset.info.class_names)),
        "target_index": encoded.indices.numpy().astype(np.int64),
        "classes": encoded.labels.numpy().astype(np.int64),
        "angles_rad": encoded.angles_rad.numpy().astype(np.float32),
    }
    if dataset.volume_m3 is not None:
        table["volume_m3"] = dataset.volume_m3.astype(np.float32)
    if dataset.aspect_deg is not None:
        table["aspect_deg"] = dataset.aspect_deg.astype(np.float32)
    if include_features:
        table["features"] = encoded.features.numpy().astype(np.float16)
    if include_subset_probs:
        subsets = enumerate_subsets(view_count)
        probs = classify_subsets(model, encoded.features, encoded.angles_rad, subsets, device=torch_device)
        by_mask = np.full((target_count, 1 << view_count, config.class_count), np.nan, dtype=np.float16)
        for column, subset in enumerate(subsets):
            by_mask[:, subset_mask(subset)] = probs[:, column]
        table["subset_probs"] = by_mask
    flat = encoded.features.reshape(target_count * view_count, -1).to(torch_device)
    with torch.no_grad():
        if config.kind == ModelKind.SV:
            table["fusion"] = np.array(model.fusion.value)
            table["view_probs"] = _probs(model.view_logits(flat), target_count, view_count)
        elif config.kind == ModelKind.IMVP:
            shape_logits, volume_logits = model.view_heads(flat)
            table["view_probs"] = _probs(shape_logits, target_count, view_count)
            table["volume_probs"] = _probs(volume_logits, target_count, view_count)
            table["shape_obs"] = shape_logits.argmax(-1).view(target_count, view_count).cpu().numpy().astype(np.int8)
            table["volume_obs"] = volume_logits.argmax(-1).view(target_count, view_count).cpu().numpy().astype(np.int8)
            net = model.bayes_net()
            for name in ("class_prior", "volume_given_class", "shape_cpt", "volume_obs_cpt"):
                table[name] = getattr(net, name).astype(np.float32)
    return atomic_write(out, lambda tmp: np.savez_compressed(tmp, **table), suffix=".npz")


_SIGNATURES = {b"\x89PNG": "a PNG image", b"\x93NUMPY": "a single .npy array", b"\x80": "a pickle",
               b"{": "JSON text", b"%PDF": "a PDF document"}


def _check_npz_signature(path: Path) -> None:
    """Refuse, by its first bytes, a file that is not a zip archive (an ``.npz``).

    Raises:
        DatasetError: the file is empty, or names what it looks like instead.
    """
    with open(path, "rb") as handle:
        head = handle.read(8)
    if not head:
        raise DatasetError(f"feature table {path} is empty; export it again with `python -m learn export-features`")
    if head.startswith(b"PK\x03\x04") or head.startswith(b"PK\x05\x06"):
        return
    looks = next((name for magic, name in _SIGNATURES.items() if head.startswith(magic)), "not an .npz archive")
    raise DatasetError(f"feature table {path} is {looks}, not an .npz written by `python -m learn export-features`")


def _probs(logits: torch.Tensor, target_count: int, view_count: int) -> np.ndarray:
    return torch.softmax(logits.float(), -1).view(target_count, view_count, -1).cpu().numpy().astype(np.float16)


def load_feature_table(path: str | Path) -> dict[str, Any]:
    """Read a table written by :func:`export_features`.

    Args:
        path: the ``.npz``.

    Returns:
        Dict of numpy arrays; string entries are Python ``str`` (``class_names`` a list).

    Raises:
        DatasetError: missing file or not a feature table.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"feature table {path} not found; write it with `python -m learn export-features`")
    _check_npz_signature(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            table = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, lzma.LZMAError) as exc:
        raise DatasetError(f"feature table {path} is truncated or corrupted ({type(exc).__name__}); "
                           "export it again with `python -m learn export-features`") from None
    if str(table.get("format", "")) != FEATURES_FORMAT:
        raise DatasetError(f"{path} is not a {FEATURES_FORMAT} feature table")
    for key, value in list(table.items()):
        if value.dtype.kind == "U":
            table[key] = value.tolist() if value.ndim else str(value)
    return table
