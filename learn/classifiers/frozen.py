"""A trained classifier frozen for policies and survey evaluation.

A DQN environment or survey planner holds, for each target, the encoder features of the views
captured so far (rows in capture order) and their angles, and asks for class probabilities after
every view. :class:`FrozenClassifier` wraps a model in eval mode without gradients and accepts
numpy or torch inputs::

    frozen = FrozenClassifier.from_checkpoint("assets/gmvatr-avg.pt")
    table = load_feature_table("assets/gmvatr-avg.test-features.npz")
    n, captured = 12, [3, 4, 2]                      # target row, slots in capture order
    probs = frozen.predict_proba(table["features"][n, captured], table["angles_rad"][n, captured])
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sonarsim.core.errors import ConfigError

__all__ = ["FrozenClassifier", "as_frozen_classifier"]


class FrozenClassifier:
    """Eval-mode, no-grad front end of a classifier: features in, probabilities out.

    numpy in and out (:meth:`predict_proba`, :meth:`predict_proba_batch`, :meth:`encode`), or
    torch tensors on its device (calling it: what the rollouts and the DQN use).

    Args:
        model: a trained classifier (:class:`learn.classifiers.interface.MultiViewClassifier`), another
            FrozenClassifier, or any object with ``classify_features(features [V, F], angles_rad [V],
            batch [V], graph_count) -> logits [G, C]`` (test stubs). A model on another device is
            copied there, not moved.
        device: where to run it (CPU is fast enough for the heads).
    """

    def __init__(self, model: Any, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        model = getattr(model, "model", model)
        if not hasattr(model, "classify_features"):
            raise ConfigError(f"classifier {type(model).__name__} has no classify_features(features, "
                              "angles_rad, batch, graph_count)")
        if isinstance(model, torch.nn.Module):
            parameter = next(iter(model.parameters()), None)
            if parameter is not None and not _same_device(parameter.device, self.device):
                model = copy.deepcopy(model).to(self.device)
            model.eval()
            for parameter in model.parameters():
                parameter.requires_grad_(False)
        self.model = model

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: torch.device | str = "cpu") -> FrozenClassifier:
        """Load and verify a checkpoint (see :func:`learn.classifiers.checkpoint.load_checkpoint`)."""
        from learn.classifiers.checkpoint import load_checkpoint

        return cls(load_checkpoint(path, device=device).model, device)

    @property
    def class_count(self) -> int:
        return self.model.config.class_count

    @property
    def feature_dim(self) -> int:
        return self.model.feature_dim

    @torch.no_grad()
    def encode(self, images: np.ndarray | torch.Tensor) -> np.ndarray:
        """Encoder features of views.

        Args:
            images: [n, H, W] or [n, 1, H, W], linear intensity.

        Returns:
            float32 [n, F].
        """
        images = self._tensor(images, torch.float32)
        if images.dim() == 3:
            images = images.unsqueeze(1)
        return self.model.encode(images).cpu().numpy()

    def _tensor(self, value: np.ndarray | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        if isinstance(value, torch.Tensor):
            return value.to(self.device, dtype)
        return torch.as_tensor(np.asarray(value), dtype=dtype, device=self.device)

    @torch.no_grad()
    def predict_proba(self, features: np.ndarray | torch.Tensor, angles_rad: np.ndarray | torch.Tensor) -> np.ndarray:
        """Class probabilities of one view set.

        Args:
            features: [n, F], rows in capture order.
            angles_rad: [n] view angles [rad].

        Returns:
            float32 [C].
        """
        return self.predict_proba_batch(features, angles_rad, np.zeros(len(features), dtype=np.int64), 1)[0]

    @torch.no_grad()
    def predict_proba_batch(self, features: np.ndarray | torch.Tensor, angles_rad: np.ndarray | torch.Tensor,
                            batch: np.ndarray | torch.Tensor | None, graph_count: int | None = None) -> np.ndarray:
        """Class probabilities of many view sets at once.

        Args:
            features: [V, F]; each set's rows contiguous and in capture order.
            angles_rad: [V] [rad].
            batch: int [V], non-decreasing set index (None: one set).
            graph_count: G (None: ``batch.max() + 1``).

        Returns:
            float32 [G, C].
        """
        x = self._tensor(features, torch.float32)
        angles = self._tensor(angles_rad, torch.float32)
        index = None if batch is None else self._tensor(batch, torch.int64)
        logits = self.model.classify_features(x, angles, index, graph_count)
        return torch.softmax(logits, dim=-1).cpu().numpy()

    @torch.no_grad()
    def __call__(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                 graph_count: int) -> torch.Tensor:
        """Class probabilities of view sets given as tensors on this device.

        Args:
            features: float32 [V, F]; each set's rows contiguous, in capture order.
            angles_rad: float32 [V] [rad].
            batch: int64 [V], non-decreasing set index.
            graph_count: G.

        Returns:
            float32 [G, C].
        """
        logits = self.model.classify_features(features, angles_rad, batch, graph_count)
        return torch.softmax(logits.float(), dim=-1)


def _same_device(a: torch.device, b: torch.device) -> bool:
    """Whether two torch devices are one (``cuda`` and ``cuda:0`` are, on a machine whose current
    CUDA device is 0)."""
    if a.type != b.type:
        return False
    if a.type != "cuda" or (a.index is not None and b.index is not None):
        return a.index == b.index
    current = torch.cuda.current_device() if torch.cuda.is_available() else 0
    return (current if a.index is None else a.index) == (current if b.index is None else b.index)


def as_frozen_classifier(classifier: Any, device: torch.device | str) -> FrozenClassifier:
    """``classifier`` itself if it is a :class:`FrozenClassifier` on ``device``, else a wrapper of its model."""
    if isinstance(classifier, FrozenClassifier) and _same_device(classifier.device, torch.device(device)):
        return classifier
    return FrozenClassifier(classifier, device)
