"""What one V-QF run trains on: the verified frozen classifier, its feature tables and the provenance.

A run's tables must come from the classifier it trains against (the tables record the weights'
SHA-256); its provenance names that classifier relative to the policy's folder and, given a test
table, records the policy's train-versus-test gap (:mod:`learn.rl.leakage`). Errors name the
arguments here (``features_train``, ``classifier_path``, ...); the CLI says which flag set them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from sonarsim.core.errors import ConfigError

from learn.classifiers.checkpoint import load_checkpoint
from learn.classifiers.features import FeatureSet
from learn.classifiers.frozen import FrozenClassifier
from learn.rl.dqn_group import GroupMember
from learn.rl.leakage import leakage_record

__all__ = ["check_features_match", "load_classifier", "load_run_inputs"]


def load_classifier(path: str | Path, device: Any) -> tuple[FrozenClassifier, dict[str, Any], Path]:
    """(frozen classifier, its sidecar, its weights path) of a verified classifier checkpoint."""
    loaded = load_checkpoint(path, device=device)
    return FrozenClassifier(loaded.model, device), loaded.sidecar, loaded.path


def check_features_match(data: FeatureSet, classifier_sidecar: dict[str, Any], what: str) -> None:
    """Refuse a feature table exported from other weights than the classifier's.

    Args:
        data: the table.
        classifier_sidecar: the classifier checkpoint's sidecar (its ``weights_sha256``).
        what: how the message names the table (e.g. ``features_train PATH``).

    Raises:
        ConfigError: the table records other weights.
    """
    recorded = data.info.get("checkpoint_sha256")
    expected = classifier_sidecar.get("weights_sha256")
    if recorded is not None and recorded != expected:
        raise ConfigError(f"{what} was exported with classifier weights {str(recorded)[:12]}..., not this "
                          f"classifier's {str(expected)[:12]}...; export it from the same classifier checkpoint")


def load_run_inputs(classifier_path: str | Path, out_path: str | Path, *, device: Any,
                    features_train: str | Path | None = None, features_val: str | Path | None = None,
                    features_test: str | Path | None = None, store: str | Path | None = None,
                    encode_batch_size: int = 64, progress: bool = True) -> GroupMember:
    """One run's classifier, training and validation data and provenance.

    Args:
        classifier_path: the classifier checkpoint the policy trains against.
        out_path: the policy's weights file (the provenance names the classifier relative to it).
        device: torch device of the classifier.
        features_train: training feature table; with ``features_val``, instead of ``store``.
        features_val: validation feature table.
        features_test: test feature table: the provenance then records the train-versus-test gap
            (``provenance["leakage"]``, :func:`learn.rl.leakage.leakage_record`).
        store: a dataset store to encode the train and val splits from, instead of tables.
        encode_batch_size: targets per encoder batch when encoding ``store``.
        progress: show a progress bar while encoding.

    Returns:
        A :class:`learn.rl.dqn_group.GroupMember`.

    Raises:
        ConfigError: a table exported from other classifier weights, or neither tables nor a store.
    """
    out = Path(out_path)
    classifier, classifier_sidecar, weights = load_classifier(classifier_path, device)
    if features_train is not None and features_val is not None:
        train_data, val_data = FeatureSet.load(features_train), FeatureSet.load(features_val)
        for data, name in ((train_data, "features_train"), (val_data, "features_val")):
            check_features_match(data, classifier_sidecar, f"{name} {data.info.get('source')}")
    elif store is not None:
        train_data, val_data = (FeatureSet.from_store(weights, store, split, device=device,
                                                      batch_size=encode_batch_size, progress=progress)
                                for split in ("train", "val"))
    else:
        raise ConfigError("give store, or features_train and features_val, as the run's training data")
    provenance: dict[str, Any] = {"classifier": {
        "path": os.path.relpath(weights.resolve(), out.resolve().parent),
        "weights_sha256": classifier_sidecar.get("weights_sha256"),
        "model_kind": classifier_sidecar.get("model_config", {}).get("kind"),
        "commit": classifier_sidecar.get("commit"),
    }}
    if features_test is not None:
        test_data = FeatureSet.load(features_test)
        check_features_match(test_data, classifier_sidecar, f"features_test {features_test}")
        provenance["leakage"] = leakage_record(classifier, train_data, test_data, device=device)
    return GroupMember(train_data, val_data, classifier, out, provenance)
