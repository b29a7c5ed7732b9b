"""Shadow and highlight ablation (``python -m learn ablate``): what each cue is worth to a classifier.

Every view of a split is classified alone three times: as it is, with every shadow pixel (store
label 2) replaced by seabed, and with every highlight pixel (label 1) replaced by seabed. The drop
in single-view accuracy is what the network draws from that cue.

Replacement: each replaced pixel takes the value of a pixel drawn uniformly, with replacement, from
the same image's seabed pixels (label 0), seeded by (seed, target, view). Drawing from the image's
own seabed keeps everything an operator would see there (its level at that range and grazing angle,
its texture and ripples, the speckle's statistics and the noise floor) without a model of it;
exponential speckle at the seabed mean would assume fully developed speckle on a uniform seabed,
which the textured, rippled seabeds of the physical model are not. An image without seabed pixels
is left as it is and counted (``images_without_seabed``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from learn.classifiers.checkpoint import device_description, load_checkpoint
from learn.dataset.store import ViewStackDataset, read_rows, open_store
from learn.core.errors import DatasetError
from learn.classifiers.evaluate import classify_subsets
from learn.core.runtime import resolve_device

__all__ = ["CONDITIONS", "LABEL_HIGHLIGHT", "LABEL_SEABED", "LABEL_SHADOW", "ablation_report", "replace_with_seabed"]

LABEL_SEABED, LABEL_HIGHLIGHT, LABEL_SHADOW = 0, 1, 2
"""The store's per-pixel labels (``sonarsim.oid.view.LABEL_NAMES``; 3 is no data)."""
CONDITIONS = {"as_is": None, "shadow_replaced": LABEL_SHADOW, "highlight_replaced": LABEL_HIGHLIGHT}
"""Ablation conditions and the label each replaces (None: none)."""


def replace_with_seabed(image: np.ndarray, labels: np.ndarray, label: int, rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    """One image with every pixel of ``label`` replaced by seeded draws from its seabed pixels.

    Args:
        image: float [H, W], linear intensity.
        labels: uint8 [H, W], the store's per-pixel labels.
        label: the label to replace (1 highlight, 2 shadow).
        rng: the draws' generator.

    Returns:
        (a new float32 [H, W] image, whether it had seabed pixels to draw from; without any the
        image is returned unchanged).
    """
    out = np.array(image, dtype=np.float32, copy=True)
    replaced = labels == label
    seabed = out[labels == LABEL_SEABED]
    if seabed.size == 0:
        return out, False
    out[replaced] = seabed[rng.integers(0, seabed.size, size=int(replaced.sum()))]
    return out, True


def _ablated_batch(images: np.ndarray, labels: np.ndarray, indices: np.ndarray, label: int, seed: int):
    """A batch [B, K, H, W] with ``label`` replaced in every view; (images, views without seabed)."""
    out = np.empty(images.shape, dtype=np.float32)
    missing = 0
    for b in range(images.shape[0]):
        for k in range(images.shape[1]):
            rng = np.random.default_rng([seed, int(indices[b]), k])
            out[b, k], ok = replace_with_seabed(images[b, k], labels[b, k], label, rng)
            missing += not ok
    return out, missing


@torch.no_grad()
def ablation_report(checkpoint: str | Path, data: str | Path, *, split: str = "val", seed: int = 0, device: str = "cpu",
                    batch_size: int = 64, progress: bool = False) -> dict[str, Any]:
    """Single-view (and all-view) accuracy of a classifier on a split under each of ``CONDITIONS``.

    Args:
        checkpoint: classifier weights (.pt) or sidecar (.json).
        data: the dataset store (with per-pixel ``labels``).
        split: the split to classify (model decisions: val).
        seed: seed of the replacement draws.
        device: torch device.
        batch_size: targets per encoder batch.
        progress: show a tqdm bar.

    Returns:
        ``{"split", "target_count", "view_count", "replacement", "conditions": {name:
        {"single_view_accuracy", "all_views_accuracy"}}, "shadow_cost", "highlight_cost",
        "replaced_pixels": {"shadow", "highlight"}, "images_without_seabed": {name: count},
        "checkpoint", "device"}``; costs are as-is minus replaced single-view accuracy.
    """
    from tqdm import tqdm

    torch_device = resolve_device(device)
    loaded = load_checkpoint(checkpoint, device=torch_device)
    model = loaded.model
    dataset = ViewStackDataset(data, split)
    group = open_store(data)
    if "labels" not in set(group.array_keys()):
        raise DatasetError(f"dataset store {data} has no per-pixel labels array; the ablation needs them "
                           "(stores written by sonarsim dataset hold one)")
    indices = dataset.indices
    view_count = dataset.info.view_count
    labels = torch.as_tensor(dataset.labels)
    angles = torch.as_tensor(dataset.angles_rad, dtype=torch.float32)
    subsets = [(k,) for k in range(view_count)] + [tuple(range(view_count))]
    features = {name: [] for name in CONDITIONS}
    missing = {name: 0 for name in CONDITIONS}
    replaced = {"shadow": 0, "highlight": 0}
    for start in tqdm(range(0, len(indices), batch_size), desc="ablate", disable=not progress, leave=False):
        chunk = indices[start:start + batch_size]
        images = read_rows(group["images"], chunk, str(data)).astype(np.float32)
        pixel_labels = read_rows(group["labels"], chunk, str(data))
        replaced["shadow"] += int((pixel_labels == LABEL_SHADOW).sum())
        replaced["highlight"] += int((pixel_labels == LABEL_HIGHLIGHT).sum())
        for name, label in CONDITIONS.items():
            batch = images
            if label is not None:
                batch, views_missing = _ablated_batch(images, pixel_labels, chunk, label, seed)
                missing[name] += views_missing
            flat = torch.as_tensor(batch, dtype=torch.float32).flatten(0, 1).unsqueeze(1).to(torch_device)
            features[name].append(model.encode(flat).float().view(len(chunk), view_count, -1).cpu())
    conditions = {}
    for name in CONDITIONS:
        probs = classify_subsets(model, torch.cat(features[name]), angles, subsets, device=torch_device)
        correct = probs.argmax(axis=-1) == labels.numpy()[:, None]
        conditions[name] = {"single_view_accuracy": float(correct[:, :view_count].mean()),
                            "all_views_accuracy": float(correct[:, view_count].mean())}
    as_is = conditions["as_is"]["single_view_accuracy"]
    return {
        "split": split,
        "target_count": int(len(indices)),
        "view_count": int(view_count),
        "replacement": "each replaced pixel drawn uniformly, with replacement, from the same image's seabed "
                       f"pixels (label 0), seeded by (seed {seed}, target, view)",
        "conditions": conditions,
        "shadow_cost": as_is - conditions["shadow_replaced"]["single_view_accuracy"],
        "highlight_cost": as_is - conditions["highlight_replaced"]["single_view_accuracy"],
        "replaced_pixels": replaced,
        "images_without_seabed": {k: v for k, v in missing.items() if k != "as_is"},
        "checkpoint": {"path": str(loaded.path), "weights_sha256": loaded.sidecar.get("weights_sha256"),
                       "input_transform": model.config.encoder.input_transform},
        "device": device_description(torch_device),
    }


def format_ablation(report: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    lines = [f"{report['split']}: {report['target_count']} targets x {report['view_count']} views"]
    for name, values in report["conditions"].items():
        lines.append(f"  {name:>18}: single view {values['single_view_accuracy']:.3f}, "
                     f"all views {values['all_views_accuracy']:.3f}")
    lines.append(f"  shadow costs {report['shadow_cost']:+.3f}, highlight costs {report['highlight_cost']:+.3f} (single view)")
    return "\n".join(lines)
