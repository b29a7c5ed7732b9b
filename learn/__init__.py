"""Multi-view classifiers for side scan sonar: the angular view graph, GMVATR and the baselines.

Every classifier has the frozen-classifier interface (:class:`MultiViewClassifier`):
``encode(images [V, 1, H, W]) -> features [V, F]`` and
``classify_features(features [V, F], angles_rad [V], batch [V]) -> logits [G, C]``.

Symbols are imported on first use, so ``import learn`` stays light (no torch_geometric, no pgmpy); it
registers the Gymnasium environment ``learn/ViewSelection-v0`` (``learn.env``, loaded on make).
The entry points that share their module's name live in those modules:
``learn.train.train(cfg)`` and ``learn.export_features.export_features(...)``.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "AngularViewGraph",
    "AugmentConfig",
    "CheckpointError",
    "ConfigError",
    "DatasetError",
    "EncoderConfig",
    "FrozenClassifier",
    "GMVATR",
    "IMVPBayesNet",
    "IMVPClassifier",
    "LearnError",
    "ModelConfig",
    "ModelKind",
    "MultiViewClassifier",
    "SingleViewClassifier",
    "SonarRandAugment",
    "SubsetPlan",
    "TrainConfig",
    "ViewEncoder",
    "ViewGCN",
    "ViewStackDataset",
    "build_model",
    "evaluate_checkpoint",
    "load_checkpoint",
    "load_feature_table",
    "save_checkpoint",
]

_HOME = {
    "AngularViewGraph": "avg",
    "AugmentConfig": "config",
    "CheckpointError": "errors",
    "ConfigError": "errors",
    "DatasetError": "errors",
    "EncoderConfig": "config",
    "FrozenClassifier": "frozen",
    "GMVATR": "gmvatr",
    "IMVPBayesNet": "imvp",
    "IMVPClassifier": "imvp",
    "LearnError": "errors",
    "ModelConfig": "config",
    "ModelKind": "config",
    "MultiViewClassifier": "models",
    "SingleViewClassifier": "baselines",
    "SonarRandAugment": "augment",
    "SubsetPlan": "augment",
    "TrainConfig": "config",
    "ViewEncoder": "encoder",
    "ViewGCN": "baselines",
    "ViewStackDataset": "data",
    "build_model": "models",
    "evaluate_checkpoint": "evaluate",
    "load_checkpoint": "checkpoint",
    "load_feature_table": "export_features",
    "save_checkpoint": "checkpoint",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'learn' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


def _register_environment() -> None:
    """Register ``learn/ViewSelection-v0`` (:class:`learn.env.ViewSelectionEnv`, imported on make)."""
    import gymnasium

    if "learn/ViewSelection-v0" not in gymnasium.registry:
        gymnasium.register(id="learn/ViewSelection-v0", entry_point="learn.env:ViewSelectionEnv")


_register_environment()
