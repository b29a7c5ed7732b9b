"""The shipped classifier and feature table that the registered environment builds from by default.

``gymnasium.make("learn/ViewSelection-v0")`` without arguments plays the test split of the shipped
GMVATR + AVG classifier: its feature table ``features/gmvatr-avg.test-features.npz`` and its
checkpoint ``classifiers/gmvatr-avg.pt`` from the shipped assets (:func:`sonarsim.core.shipped.assets_dir`,
found through ``importlib.resources``, so an installed wheel works as the checkout does).
``gymnasium.make(..., data=..., classifier=...)`` overrides both.
"""

from __future__ import annotations

from typing import Any

from learn.core.errors import DatasetError

__all__ = ["DEFAULT_CLASSIFIER_KIND", "shipped_environment_inputs"]

DEFAULT_CLASSIFIER_KIND = "gmvatr-avg"
"""Classifier whose shipped features and checkpoint the environment uses by default."""


def shipped_environment_inputs(kind: str = DEFAULT_CLASSIFIER_KIND, *, device: str = "cpu") -> tuple[Any, Any]:
    """The shipped test-split features and frozen classifier of one classifier kind.

    Returns:
        (``learn.classifiers.features.FeatureSet``, ``learn.classifiers.frozen.FrozenClassifier`` on ``device``).

    Raises:
        DatasetError: a file is missing, or the table was exported from another checkpoint.
        CheckpointError: the checkpoint is corrupted or does not match its sidecar.
    """
    from sonarsim.core.shipped import assets_dir

    from learn.classifiers.checkpoint import read_sidecar
    from learn.classifiers.features import FeatureSet
    from learn.classifiers.frozen import FrozenClassifier

    root = assets_dir()
    table_path = root / "features" / f"{kind}.test-features.npz"
    checkpoint_path = root / "classifiers" / f"{kind}.pt"
    for path in (table_path, checkpoint_path):
        if not path.is_file():
            raise DatasetError(f"shipped file {path} is missing: pass data=... and classifier=... instead")
    data = FeatureSet.load(table_path)
    expected = read_sidecar(checkpoint_path).get("weights_sha256")
    if data.info.get("checkpoint_sha256") != expected:
        raise DatasetError(f"shipped {table_path} was not exported from {checkpoint_path}: ship both from one run")
    return data, FrozenClassifier.from_checkpoint(checkpoint_path, device=device)
