"""learn: multi-view classifiers for side scan sonar and the V-QF view policy.

Owns: view encoders, the angular view graph, GMVATR and the baselines (``models`` the base,
``factory`` the constructor), IMVP, training and evaluation, checkpoints (``checkpoint``, classifiers
and V-QF policies), the frozen-classifier wrapper (``frozen``), feature tables (``features``), the
V-QF MDP (``env`` the Gymnasium environment, ``rollouts`` the batched one), the V-QF network and its
greedy action (``vqf``), DQN training (``dqn``), the view policies (``view_policies``, numpy only,
which ``planning`` drives; ``policies`` on feature tables), plots (``plots``) and the CLIs
(``cli``, ``policy_cli``; no library module imports them). May import ``sonarsim``; must not import
``planning``.

Every classifier has the frozen-classifier interface (:class:`MultiViewClassifier`):
``encode(images [V, 1, H, W]) -> features [V, F]`` and
``classify_features(features [V, F], angles_rad [V], batch [V]) -> logits [G, C]``.

Symbols are imported on first use, so ``import learn`` stays light (no torch_geometric, no pgmpy); it
registers the Gymnasium environment ``learn/ViewSelection-v0`` (``learn.rl.env``, loaded on make).
The entry points that share their module's name live in those modules:
``learn.classifiers.train.train(cfg)`` and ``learn.classifiers.export_features.export_features(...)``.
"""

from __future__ import annotations

from sonarsim.core.interrupt import install_if_program as _install_if_program

_install_if_program(__name__)  # Ctrl-C handled before any heavy import (sonarsim.core.interrupt)

import importlib
from typing import Any

__all__ = [
    "AngularViewGraph",
    "AugmentConfig",
    "CheckpointError",
    "ConfigError",
    "DQNConfig",
    "DatasetError",
    "EncoderConfig",
    "FeatureSet",
    "FrozenClassifier",
    "GMVATR",
    "IMVPBayesNet",
    "IMVPClassifier",
    "LearnError",
    "ModelConfig",
    "ModelKind",
    "MultiViewClassifier",
    "QNetworkConfig",
    "SingleViewClassifier",
    "SonarRandAugment",
    "SubsetPlan",
    "TrainConfig",
    "ViewEncoder",
    "ViewGCN",
    "ViewQNetwork",
    "ViewReward",
    "ViewStackDataset",
    "build_model",
    "evaluate_checkpoint",
    "greedy_action",
    "load_checkpoint",
    "load_feature_table",
    "load_policy_checkpoint",
    "register_environments",
    "save_checkpoint",
    "save_policy_checkpoint",
    "train_dqn",
]

_HOME = {
    "AngularViewGraph": "classifiers.avg",
    "register_environments": "rl.registration",
    "AugmentConfig": "core.config",
    "CheckpointError": "core.errors",
    "ConfigError": "core.errors",
    "DQNConfig": "rl.dqn",
    "DatasetError": "core.errors",
    "EncoderConfig": "core.config",
    "FeatureSet": "classifiers.features",
    "FrozenClassifier": "classifiers.frozen",
    "GMVATR": "classifiers.gmvatr",
    "IMVPBayesNet": "classifiers.imvp",
    "IMVPClassifier": "classifiers.imvp",
    "LearnError": "core.errors",
    "ModelConfig": "core.config",
    "ModelKind": "core.config",
    "MultiViewClassifier": "classifiers.interface",
    "QNetworkConfig": "rl.vqf",
    "SingleViewClassifier": "classifiers.baselines",
    "SonarRandAugment": "dataset.augment",
    "SubsetPlan": "dataset.augment",
    "TrainConfig": "core.config",
    "ViewEncoder": "classifiers.encoder",
    "ViewGCN": "classifiers.baselines",
    "ViewQNetwork": "rl.vqf",
    "ViewReward": "rl.rollouts",
    "ViewStackDataset": "dataset.store",
    "build_model": "classifiers.factory",
    "evaluate_checkpoint": "classifiers.evaluate",
    "greedy_action": "rl.vqf",
    "load_checkpoint": "classifiers.checkpoint",
    "load_feature_table": "classifiers.export_features",
    "load_policy_checkpoint": "classifiers.checkpoint",
    "save_checkpoint": "classifiers.checkpoint",
    "save_policy_checkpoint": "classifiers.checkpoint",
    "train_dqn": "rl.dqn",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'learn' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


importlib.import_module(".rl.registration", __name__).register_environments()
