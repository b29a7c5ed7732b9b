"""Evaluation of a classifier by number of views (``python -m learn evaluate``).

For every number of views n in 1..K, every one of the C(K, n) view subsets of every target is
classified (K = 6 gives 63 subsets, all of them; the CNN runs once per view). A subset's views are
given in ascending slot order, which is the capture order for GMVATR+AVG. Reported per n: accuracy
and macro recall over all (target, subset) pairs, per-class recall and the confusion matrix (rows:
true class, columns: predicted). ``balanced_accuracy`` is the mean over n, the metric used for
model selection in training. For IMVP the greedy Bayes-net view planner is also run from every
first slot (accuracy, macro recall and average views at the 0.85 stop threshold).

The JSON file holds the metrics and every target's class probabilities for every subset.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader

from sonarsim.core.atomic import atomic_write_text, written_together
from sonarsim.core.provenance import provenance_record

from learn.dataset.augment import SubsetPlan, enumerate_subsets
from learn.classifiers.checkpoint import device_description, load_checkpoint
from learn.core.config import Fusion, ModelKind
from learn.dataset.store import SPLITS, ViewStackDataset
from sonarsim.core.errors import ConfigError
from learn.classifiers.interface import MultiViewClassifier
from learn.core.plots import plot_confusions, png_if_drawable
from learn.core.runtime import resolve_device

__all__ = [
    "EncodedSplit",
    "balanced_accuracy",
    "classify_subsets",
    "confusion_matrix",
    "encode_dataset",
    "evaluate_checkpoint",
    "format_report",
    "macro_recall",
    "metrics_by_view_count",
    "parse_view_counts",
]


class EncodedSplit(NamedTuple):
    """Encoder features and labels of every target of a split (CPU tensors)."""

    features: torch.Tensor
    """float32 [N, K, F]"""
    angles_rad: torch.Tensor
    """float32 [N, K], offsets from the first contact [rad]"""
    labels: torch.Tensor
    """int64 [N]"""
    indices: torch.Tensor
    """int64 [N], store index of each target"""


@torch.no_grad()
def encode_dataset(model: MultiViewClassifier, dataset: ViewStackDataset, *, device: torch.device,
                   batch_size: int = 64, progress: bool = False) -> EncodedSplit:
    """Encode every view of every target (eval mode, no augmentation).

    Args:
        model: the classifier (its encoder is used).
        dataset: the split.
        device: where to run the encoder.
        batch_size: targets per batch.
        progress: show a tqdm bar.

    Returns:
        The features, angles, labels and store indices.
    """
    from tqdm import tqdm

    was_training = model.training
    model.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    features, angles, labels, indices = [], [], [], []
    for stack in tqdm(loader, desc="encode", disable=not progress, leave=False):
        target_count, view_count = stack.images.shape[:2]
        images = stack.images.to(device).flatten(0, 1)
        features.append(model.encode(images).float().view(target_count, view_count, -1).cpu())
        angles.append(stack.angles_rad)
        labels.append(stack.label)
        indices.append(stack.index)
    model.train(was_training)
    return EncodedSplit(torch.cat(features), torch.cat(angles), torch.cat(labels), torch.cat(indices))


@torch.no_grad()
def classify_subsets(model: MultiViewClassifier, features: torch.Tensor, angles_rad: torch.Tensor,
                     subsets: list[tuple[int, ...]], *, device: torch.device,
                     targets_per_chunk: int = 256) -> np.ndarray:
    """Class probabilities of view subsets of every target from stored features.

    Args:
        model: the classifier.
        features: [N, K, F] encoder features.
        angles_rad: [N, K] view angles [rad].
        subsets: slot tuples; each is classified with its slots in the given order.
        device: where to run the head.
        targets_per_chunk: targets classified together.

    Returns:
        float32 [N, S, C].
    """
    was_training = model.training
    model.eval()
    target_total, view_count, _ = features.shape
    plan = SubsetPlan(view_count, subsets)
    out = []
    for start in range(0, target_total, targets_per_chunk):
        chunk = slice(start, min(start + targets_per_chunk, target_total))
        feats = features[chunk].to(device)
        count = feats.shape[0]
        expanded = plan.expand(count, device)
        logits = model.classify_features(feats.reshape(count * view_count, -1)[expanded.node_view],
                                         angles_rad[chunk].to(device).reshape(-1)[expanded.node_view],
                                         expanded.batch, expanded.graph_count)
        out.append(torch.softmax(logits, dim=-1).view(count, plan.subset_count, -1).cpu())
    model.train(was_training)
    return torch.cat(out).numpy().astype(np.float32)


def confusion_matrix(true: np.ndarray, predicted: np.ndarray, class_count: int) -> np.ndarray:
    """int64 [C, C] counts; row = true class, column = predicted class."""
    matrix = np.zeros((class_count, class_count), dtype=np.int64)
    np.add.at(matrix, (np.asarray(true, np.int64), np.asarray(predicted, np.int64)), 1)
    return matrix


def _recalls(confusion: np.ndarray) -> np.ndarray:
    support = confusion.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(support > 0, np.diag(confusion) / np.maximum(support, 1), np.nan)


def macro_recall(confusion: np.ndarray) -> float:
    """Mean recall over the classes that occur (rows with support)."""
    recalls = _recalls(confusion)
    return float(np.nanmean(recalls)) if np.isfinite(recalls).any() else float("nan")


def metrics_by_view_count(probs: np.ndarray, labels: np.ndarray, subsets: list[tuple[int, ...]],
                          class_count: int) -> dict[int, dict[str, Any]]:
    """Accuracy, macro recall, per-class recall and confusion for each subset size.

    Args:
        probs: [N, S, C] class probabilities.
        labels: [N] true classes.
        subsets: the S subsets, aligned with ``probs``.
        class_count: C.

    Returns:
        {n: {"accuracy", "macro_recall", "class_recall", "confusion", "subset_count", "sample_count"}}.
    """
    labels = np.asarray(labels, np.int64)
    predicted = probs.argmax(axis=-1)  # [N, S]
    sizes = np.array([len(s) for s in subsets])
    result = {}
    for size in sorted(set(sizes.tolist())):
        columns = np.flatnonzero(sizes == size)
        pred = predicted[:, columns].reshape(-1)
        true = np.repeat(labels, columns.size)
        confusion = confusion_matrix(true, pred, class_count)
        result[int(size)] = {
            "accuracy": float((pred == true).mean()),
            "macro_recall": macro_recall(confusion),
            "class_recall": [None if not math.isfinite(r) else float(r) for r in _recalls(confusion)],
            "confusion": confusion.tolist(),
            "subset_count": int(columns.size),
            "sample_count": int(pred.size),
        }
    return result


def balanced_accuracy(probs: np.ndarray, labels: np.ndarray, subsets: list[tuple[int, ...]]) -> float:
    """Mean over subset sizes of the accuracy over all subsets of that size."""
    by_size = metrics_by_view_count(probs, labels, subsets, probs.shape[-1])
    return float(np.mean([m["accuracy"] for m in by_size.values()]))


def parse_view_counts(text: str | None, view_count: int) -> list[int]:
    """Parse ``--views``: ``1..6``, ``2``, ``1,3,6`` or ``2..4,6``; None means 1..K.

    Raises:
        ConfigError: malformed, or a count outside 1..K.
    """
    if text is None:
        return list(range(1, view_count + 1))
    counts: set[int] = set()
    try:
        for part in text.split(","):
            part = part.strip()
            if ".." in part:
                low, high = (int(v) for v in part.split(".."))
                counts.update(range(low, high + 1))
            else:
                counts.add(int(part))
    except ValueError:
        raise ConfigError(f"views must look like 1..{view_count}, 3 or 1,2,6 (got {text!r})", fields=('views',)) from None
    if not counts or min(counts) < 1 or max(counts) > view_count:
        raise ConfigError(f"views must lie in 1..{view_count} (got {text!r})", fields=('views',))
    return sorted(counts)


def _imvp_policy_metrics(model: MultiViewClassifier, encoded: EncodedSplit, class_count: int,
                         device: torch.device) -> dict[str, Any]:
    """Greedy IMVP planning from every first slot of every target."""
    from learn.classifiers.imvp import STOP_THRESHOLD

    net = model.bayes_net()
    target_count, view_count, _ = encoded.features.shape
    with torch.no_grad():
        shape_obs, volume_obs = model.observations(encoded.features.reshape(target_count * view_count, -1).to(device))
    shape_obs = shape_obs.view(target_count, view_count).cpu().numpy()
    volume_obs = volume_obs.view(target_count, view_count).cpu().numpy()
    true, predicted, views = [], [], []
    for n in range(target_count):
        for first in range(view_count):
            result = net.run_greedy(shape_obs[n], volume_obs[n], first, STOP_THRESHOLD)
            true.append(int(encoded.labels[n]))
            predicted.append(result.predicted_class)
            views.append(len(result.slots))
    confusion = confusion_matrix(np.array(true), np.array(predicted), class_count)
    return {
        "threshold": STOP_THRESHOLD,
        "accuracy": float(np.mean(np.array(true) == np.array(predicted))),
        "macro_recall": macro_recall(confusion),
        "average_views": float(np.mean(views)),
        "views_sd": float(np.std(views)),
        "confusion": confusion.tolist(),
        "runs": len(views),
    }


def _load_for_evaluation(checkpoint, data, split: str, fusion: str | None, torch_device):
    """The checkpoint (with ``fusion`` applied, SV only) and the split of the store, checked to match."""
    loaded = load_checkpoint(checkpoint, device=torch_device)
    model, config = loaded.model, loaded.model.config
    if fusion is not None:
        if config.kind != ModelKind.SV:
            raise ConfigError(f"fusion applies to sv models only (checkpoint is {config.kind.value})", fields=('fusion',))
        model.fusion = Fusion(fusion)
    dataset = ViewStackDataset(data, split, volume_bin_edges_m3=config.volume_bin_edges_m3,
                               aspect_bin_count=config.aspect_bins)
    info = dataset.info
    if info.view_count != config.view_count or len(info.class_names) != config.class_count:
        raise ConfigError(f"store {data} has {info.view_count} views and {len(info.class_names)} classes, "
                          f"checkpoint expects {config.view_count} and {config.class_count}")
    return loaded, dataset


def evaluate_checkpoint(
    checkpoint: str | Path,
    data: str | Path,
    split: str = "test",
    *,
    views: str | None = None,
    batch_size: int = 64,
    device: str | None = None,
    json_path: str | Path | None = None,
    fusion: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate a checkpoint on a split of a store and write the JSON and confusion PNG.

    Args:
        checkpoint: weights file or sidecar.
        data: dataset store.
        split: ``train``, ``val``, ``test`` or ``all``.
        views: view counts to evaluate (see :func:`parse_view_counts`).
        batch_size: targets per encoder batch.
        device: torch device (None: cuda if available).
        json_path: output JSON (None: ``<checkpoint stem>.eval-<split>.json`` beside the weights);
            the PNG gets the same stem with ``.confusion.png``.
        fusion: SV only, ``mean`` or ``or`` (None: the checkpoint's).
        progress: show progress bars.

    Returns:
        The result dict that was written to JSON.
    """
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {', '.join(SPLITS)} (got {split!r})", fields=('split',))
    torch_device = resolve_device(device)
    loaded, dataset = _load_for_evaluation(checkpoint, data, split, fusion, torch_device)
    model, config, info = loaded.model, loaded.model.config, dataset.info
    view_counts = parse_view_counts(views, config.view_count)
    subsets = [s for s in enumerate_subsets(config.view_count) if len(s) in view_counts]
    encoded = encode_dataset(model, dataset, device=torch_device, batch_size=batch_size, progress=progress)
    probs = classify_subsets(model, encoded.features, encoded.angles_rad, subsets, device=torch_device)
    labels = encoded.labels.numpy()
    by_size = metrics_by_view_count(probs, labels, subsets, config.class_count)
    result: dict[str, Any] = {
        "checkpoint": str(loaded.path),
        "checkpoint_sha256": loaded.sidecar.get("weights_sha256"),
        "model_kind": config.kind.value,
        "fusion": model.fusion.value if config.kind == ModelKind.SV else None,
        "data": str(data),
        "dataset_seed": info.attrs.get("seed"),
        "split": split,
        "target_count": int(labels.shape[0]),
        "class_names": list(info.class_names),
        "view_counts": view_counts,
        "subset_order": "ascending slot order (capture order for order-dependent models)",
        "metrics": {str(n): m for n, m in by_size.items()},
        "balanced_accuracy": float(np.mean([m["accuracy"] for m in by_size.values()])),
        **provenance_record(device=device_description(torch_device), argv=sys.argv),
    }
    if config.kind == ModelKind.IMVP and bool(model.bayes_fitted):
        result["imvp_policy"] = _imvp_policy_metrics(model, encoded, config.class_count, torch_device)
    result["predictions"] = {
        "target_index": encoded.indices.tolist(),
        "class": labels.tolist(),
        "subsets": [list(s) for s in subsets],
        "probabilities": np.round(probs, 6).tolist(),
    }
    if json_path is None:
        json_path = loaded.path.with_name(f"{loaded.path.stem}.eval-{split}.json")
    json_path = Path(json_path)
    png_path = json_path.with_suffix(".confusion.png")
    with written_together(json_path, png_if_drawable(png_path)) as (json_tmp, png_tmp):  # the JSON and its figure together
        atomic_write_text(json_tmp, json.dumps(result) + "\n")
        if png_tmp:
            plot_confusions(result, png_tmp)
    result["json_path"] = str(json_path)
    result["png_path"] = str(png_path)
    return result


def format_report(result: dict[str, Any]) -> str:
    """Human-readable summary: a table by view count and the confusion for the most views."""
    names = result["class_names"]
    lines = [f"{result['model_kind']}" + (f" (fusion {result['fusion']})" if result.get("fusion") else "")
             + f" on {result['split']} split: {result['target_count']} targets",
             f"{'views':>5} {'subsets':>7} {'accuracy':>9} {'macro recall':>13}"]
    for n, m in result["metrics"].items():
        lines.append(f"{n:>5} {m['subset_count']:>7} {m['accuracy']:>9.4f} {m['macro_recall']:>13.4f}")
    lines.append(f"balanced accuracy (mean over view counts): {result['balanced_accuracy']:.4f}")
    if "imvp_policy" in result:
        p = result["imvp_policy"]
        lines.append(f"IMVP greedy policy (stop at {p['threshold']}): accuracy {p['accuracy']:.4f}, "
                     f"macro recall {p['macro_recall']:.4f}, average views {p['average_views']:.2f}")
    last = list(result["metrics"])[-1]
    confusion = np.array(result["metrics"][last]["confusion"])
    width = max(8, max(len(n) for n in names) + 1)
    lines.append(f"confusion matrix, {last} views (rows true, columns predicted):")
    lines.append(" " * width + "".join(f"{n[:width - 1]:>{width}}" for n in names))
    for name, row in zip(names, confusion):
        lines.append(f"{name:<{width}}" + "".join(f"{v:>{width}d}" for v in row))
    return "\n".join(lines)
