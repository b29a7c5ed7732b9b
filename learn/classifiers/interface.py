"""The frozen-classifier interface shared by every model (the factory is ``learn.classifiers.factory``).

Every classifier splits into two calls so that a policy (the V-QF DQN, a survey planner) can run a
frozen classifier on stored features without re-running the CNN:

- ``encode(images [V, 1, H, W]) -> features [V, F]``: the view encoder, one row per view.
- ``classify_features(features [V, F], angles_rad [V], batch [V]) -> logits [G, C]``: one logit row
  per view set (graph). A graph's nodes are contiguous rows, and their order within the graph is
  the capture order. ``angles_rad`` may be absolute or relative to any reference: only
  differences enter the models (IMVP rounds them to view slots).

``forward(images, angles_rad, batch)`` is ``classify_features(encode(images), ...)``.
"""

from __future__ import annotations

import torch
from torch import nn

from learn.core.config import ModelConfig
from learn.classifiers.encoder import ViewEncoder

__all__ = ["MultiViewClassifier"]


class MultiViewClassifier(nn.Module):
    """Base of all classifiers: an encoder plus a view-set head (see module docstring).

    Args:
        config: model configuration.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = ViewEncoder(config.encoder)

    @property
    def feature_dim(self) -> int:
        """F, the size of one view's encoder features."""
        return self.encoder.feature_dim

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Encode views.

        Args:
            images: float [V, 1, H, W], linear sonar intensity.

        Returns:
            features: [V, F].
        """
        return self.encoder(images)

    def classify_features(
        self,
        features: torch.Tensor,
        angles_rad: torch.Tensor,
        batch: torch.Tensor | None = None,
        graph_count: int | None = None,
    ) -> torch.Tensor:
        """Class logits of view sets from their encoder features.

        The head always runs in float32 (autocast off): it is cheap, and its degree
        normalisation and Bayes products are safer at full precision.

        Args:
            features: [V, F] encoder features of the captured views.
            angles_rad: [V] each view's angle [rad] (any common reference).
            batch: int64 [V], the graph of each view, non-decreasing (None: one graph). Within a
                graph, row order is capture order.
            graph_count: G (None: ``batch.max() + 1``); pass it to avoid a device sync.

        Returns:
            logits: float32 [G, C]; ``softmax`` gives class probabilities.
        """
        if features.dim() != 2:
            raise ValueError(f"features must be [V, F], got {tuple(features.shape)}")
        view_total = features.shape[0]
        angles_rad = angles_rad.reshape(-1)
        if angles_rad.shape[0] != view_total:
            raise ValueError(f"angles_rad has {angles_rad.shape[0]} entries for {view_total} views")
        if batch is None:
            batch = torch.zeros(view_total, dtype=torch.long, device=features.device)
            graph_count = 1 if graph_count is None else graph_count
        else:
            batch = batch.reshape(-1).long()
            if batch.shape[0] != view_total:
                raise ValueError(f"batch has {batch.shape[0]} entries for {view_total} views")
            # The order check reads the device; with graph_count given on a GPU it is skipped so that
            # a training step never waits (the callers' orders are checked by the CPU tests).
            checked = graph_count is None or batch.device.type == "cpu"
            if checked and view_total > 1 and bool((batch[1:] < batch[:-1]).any()):
                raise ValueError("batch must be non-decreasing: each graph's views contiguous")
            if graph_count is None:
                graph_count = int(batch.max()) + 1 if view_total else 0
        with torch.autocast(device_type=features.device.type, enabled=False):
            return self._classify(features.float(), angles_rad.float(), batch, int(graph_count))

    def _classify(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                  graph_count: int) -> torch.Tensor:
        """The model's head on validated float32 inputs: every subclass implements it."""
        raise NotImplementedError

    def forward(
        self,
        images: torch.Tensor,
        angles_rad: torch.Tensor,
        batch: torch.Tensor | None = None,
        graph_count: int | None = None,
    ) -> torch.Tensor:
        """Class logits [G, C] of view sets from images [V, 1, H, W] (see ``classify_features``)."""
        return self.classify_features(self.encode(images), angles_rad, batch, graph_count)

