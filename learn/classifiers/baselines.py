"""Baselines of the paper (Sec. IV-B): View-GCN and the single-view classifier (SV+OR, SV+MEAN).

View-GCN (Wei et al., CVPR 2020, https://arxiv.org/abs/2011.13244) builds its view graph from the
k nearest views; here the distance is the wrapped angle difference on the ring of viewing angles
and the GNN is GMVATR's (:class:`learn.classifiers.gmvatr.GCNStack`), as in the paper's comparison. Each view
is linked to every view at most as far as its k-th nearest (ties at that distance all kept, so the
graph does not depend on the views' order), the links are made symmetric, self loops are added,
and every weight is 1. A graph of at most k + 1 views is fully connected.

The single-view classifier is an encoder and a linear layer per view; a view set's class
probabilities are fused as p(X) = max_i p(x_i) (SV+OR, renormalised) or (1/k) sum_i p(x_i)
(SV+MEAN). Its ``classify_features`` returns log fused probabilities as logits.
"""

from __future__ import annotations

import torch
from torch import nn

from learn.classifiers._pyg import global_max_pool, global_mean_pool, to_dense_batch
from learn.classifiers.avg import graph_positions, wrap_angle_rad
from learn.core.config import Fusion, ModelConfig
from learn.classifiers.gmvatr import GCNStack
from learn.classifiers.interface import MultiViewClassifier

__all__ = ["SingleViewClassifier", "ViewGCN", "knn_ring_edges"]

_TIE_TOLERANCE_RAD = 1e-4
"""Angular distances closer than this to the k-th nearest count as ties."""


def knn_ring_edges(angles_rad: torch.Tensor, batch: torch.Tensor, graph_count: int, k: int) -> torch.Tensor:
    """Symmetric k-nearest-neighbour graph over viewing angle on a ring, self loops included.

    Args:
        angles_rad: float [V], each view's angle [rad].
        batch: int64 [V], non-decreasing graph index.
        graph_count: G.
        k: neighbours per view (ties at the k-th distance all kept).

    Returns:
        edge_index: int64 [2, E], rows (source, target).
    """
    counts, ptr, _ = graph_positions(batch, graph_count)
    angles, mask = to_dense_batch(angles_rad, batch, batch_size=graph_count)  # [G, n_max]
    n_max = angles.shape[1]
    distance = wrap_angle_rad(angles[:, None, :] - angles[:, :, None]).abs()  # [G, target, source]
    valid = mask[:, :, None] & mask[:, None, :]
    eye = torch.eye(n_max, dtype=torch.bool, device=angles.device)
    candidate = valid & ~eye
    distance = distance.masked_fill(~candidate, float("inf"))
    # Distance of each view's k-th nearest other view (k capped at n - 1).
    k_eff = torch.clamp(counts - 1, max=k).clamp_min(1)  # [G]
    ranked = torch.sort(distance, dim=-1).values
    kth = torch.gather(ranked, 2, (k_eff - 1)[:, None, None].expand(-1, n_max, 1))
    adjacency = candidate & (distance <= kth + _TIE_TOLERANCE_RAD)
    adjacency = adjacency | adjacency.transpose(1, 2)
    adjacency = adjacency | (eye & valid)
    graph, target, source = adjacency.nonzero(as_tuple=True)
    return torch.stack([ptr[graph] + source, ptr[graph] + target])


class ViewGCN(MultiViewClassifier):
    """GMVATR's GNN on a kNN-on-ring view graph (the paper's View-GCN baseline).

    Args:
        config: model configuration (``knn_k`` neighbours).

    Shapes:
        classify_features: features (V, F), angles_rad (V,), batch (V,) -> logits (G, C)
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        self.k = config.knn_k
        self.gnn = GCNStack(self.feature_dim, config.gnn_hidden, config.gnn_layers, config.class_count,
                            config.pooling, config.dropout)

    def _classify(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                  graph_count: int) -> torch.Tensor:
        edge_index = knn_ring_edges(angles_rad, batch, graph_count, self.k)
        return self.gnn(features, edge_index, None, batch, graph_count)


class SingleViewClassifier(MultiViewClassifier):
    """Per-view classifier whose probabilities are fused by max (OR) or mean (MEAN).

    Args:
        config: model configuration; ``config.fusion`` is the default rule.

    Attributes:
        fusion: the rule used by ``classify_features``; may be changed after loading.

    Shapes:
        view_logits: features (V, F) -> (V, C)
        classify_features: features (V, F), angles_rad (V,), batch (V,) -> log p(X) (G, C)
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        self.fusion = Fusion(config.fusion)
        self.dropout = nn.Dropout(config.dropout)
        self.head = nn.Linear(self.feature_dim, config.class_count)

    def view_logits(self, features: torch.Tensor) -> torch.Tensor:
        """Class logits of each view on its own, [V, C]."""
        return self.head(self.dropout(features.float()))

    def _classify(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                  graph_count: int) -> torch.Tensor:
        probs = torch.softmax(self.view_logits(features), dim=-1)
        if self.fusion == Fusion.MEAN:
            fused = global_mean_pool(probs, batch, size=graph_count)
        else:
            fused = global_max_pool(probs, batch, size=graph_count)
            fused = fused / fused.sum(dim=-1, keepdim=True)
        return torch.log(fused.clamp_min(1e-12))
