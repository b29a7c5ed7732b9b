"""Quick difficulty check of a dataset store: is one view ambiguous and are six views informative?

    python benchmarks/calibrate_difficulty.py --data DIR --json results/performance/difficulty_cpu.json

A small classifier that trains on a CPU in seconds, not the paper's networks: per-view features
(log intensity block-averaged to 24 x 24, plus the fractions of highlight and shadow pixels and the
highlight's and shadow's extents along track and in range), standardised, into a multinomial
logistic regression whose strength is chosen on the validation split. Single-view accuracy is every
test view classified alone; n-view accuracy fuses the views' class probabilities by their mean over
every n-subset of a target's views. The paper's single-view accuracy is 0.63 (its single pass) and
its multi-view models reach 0.9 to 0.99 with six views: a store is "calibrated" when one view lands
near 0.6 to 0.8 and six reach about 0.9 or more with a strong classifier. This proxy is weaker than
a CNN, so it bounds the single-view figure from below; the learning issue's classifiers are the
real check.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_text
from sonarsim.core.provenance import provenance_record


def view_features(images: np.ndarray, labels: np.ndarray, block: int = 5) -> np.ndarray:
    """float32 [V, F] features of views: images and labels [V, 120, 120]."""
    v, h, w = images.shape
    logs = np.log1p(images.astype(np.float32) / (np.median(images, axis=(1, 2), keepdims=True) + 1e-6))
    pooled = logs.reshape(v, h // block, block, w // block, block).mean(axis=(2, 4)).reshape(v, -1)
    extras = []
    for label in (1, 2):  # highlight, shadow
        mask = labels == label
        rows = mask.any(axis=2).sum(axis=1)
        cols = mask.any(axis=1).sum(axis=1)
        extras += [mask.mean(axis=(1, 2)), rows / h, cols / w]
    return np.concatenate([pooled, np.stack(extras, axis=1)], axis=1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help="dataset store")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    p.add_argument("--seed", type=int, default=0, help="seed of the classifier")
    args = p.parse_args(argv)
    from sonarsim.dataset.zarr_v3 import open_v3_group
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler

    start = time.perf_counter()
    group = open_v3_group(args.data, mode="r")
    images = np.asarray(group["images"][:], dtype=np.float32)
    labels = np.asarray(group["labels"][:])
    classes = np.asarray(group["classes"][:])
    split = np.asarray(group["split"][:])
    n, k = images.shape[:2]
    features = view_features(images.reshape(n * k, *images.shape[2:]), labels.reshape(n * k, *labels.shape[2:])).reshape(n, k, -1)

    def flat(s):
        rows = np.flatnonzero(split == s)
        return features[rows].reshape(len(rows) * k, -1), np.repeat(classes[rows], k), rows

    x_train, y_train, _ = flat(0)
    x_val, y_val, _ = flat(1)
    scaler = StandardScaler().fit(x_train)
    best = None
    for c in (0.003, 0.01, 0.03, 0.1, 0.3):
        model = LogisticRegression(C=c, max_iter=2000, random_state=args.seed).fit(scaler.transform(x_train), y_train)
        accuracy = float((model.predict(scaler.transform(x_val)) == y_val).mean())
        if best is None or accuracy > best[0]:
            best = (accuracy, c, model)
    val_accuracy, strength, model = best
    test_rows = np.flatnonzero(split == 2)
    probs = model.predict_proba(scaler.transform(features[test_rows].reshape(len(test_rows) * k, -1))).reshape(len(test_rows), k, -1)
    truth = classes[test_rows]
    by_views = {}
    for m in range(1, k + 1):
        hits = []
        for subset in itertools.combinations(range(k), m):
            fused = probs[:, list(subset)].mean(axis=1)
            hits.append((model.classes_[fused.argmax(axis=1)] == truth).mean())
        by_views[m] = float(np.mean(hits))
    result = {
        "data": str(args.data), "targets": int(n), "views": int(k),
        "train_targets": int((split == 0).sum()), "test_targets": int(len(test_rows)),
        "classifier": f"logistic regression (C = {strength}, chosen on val: {val_accuracy:.3f})",
        "test_accuracy_by_views": by_views,
        "store_config_seed": group.attrs.get("seed"), "store_commit": group.attrs.get("commit"),
        **provenance_record(device="cpu", argv=sys.argv),
        "wall_s": time.perf_counter() - start,
    }
    for m, accuracy in by_views.items():
        print(f"{m} view{'s' if m > 1 else ' '}: test accuracy {accuracy:.3f}")
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
