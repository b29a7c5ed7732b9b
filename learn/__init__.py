"""learn: multi-view classifiers for side scan sonar and the V-QF view policy.

The package is six layers, one folder each; a layer imports only the layers before it (and
``sonarsim``; never ``planning``):

- ``learn.core``: errors, the classifier configs, devices and seeding, size limits, the plateau
  stopping rule, the plots;
- ``learn.dataset``: reading the dataset store ``sonarsim dataset`` writes, augmentation, the policy
  holdout;
- ``learn.classifiers``: the view encoder, the angular view graph, GMVATR and the baselines, IMVP,
  training, evaluation, checkpoints, the frozen classifier and the feature tables;
- ``learn.rl``: the V-QF MDP (the Gymnasium environment and the batched rollouts), the V-QF network
  and its checkpoints, DQN training, the view policies (``learn.rl.view_policies``, numpy only,
  which ``planning`` drives);
- ``learn.analysis``: the headroom, the diagnostic, paired comparisons, the ablation, reports;
- ``learn/cli/``: the command lines (``python -m learn``, ``sonarsim-learn``); nothing imports them.

Every classifier has the frozen-classifier interface (:class:`MultiViewClassifier`):
``encode(images [V, 1, H, W]) -> features [V, F]`` and
``classify_features(features [V, F], angles_rad [V], batch [V]) -> logits [G, C]``.

The names below are the public API, one import path each (``from learn import GMVATR``); they are
imported on first use, so ``import learn`` stays light (no torch_geometric, no pgmpy). It registers
the Gymnasium environment ``learn/ViewSelection-v0`` (``learn.rl.env``, loaded on make). An invalid
configuration value raises the project's one :class:`sonarsim.core.errors.ConfigError`.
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
    "load_policy_checkpoint": "rl.policy_checkpoint",
    "save_checkpoint": "classifiers.checkpoint",
    "save_policy_checkpoint": "rl.policy_checkpoint",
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
