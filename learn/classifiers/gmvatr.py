"""GMVATR, the Graph Multi-View ATR network of the paper (Sec. III-B.2).

A CNN encodes each captured view; three GCNConv layers of width 64 (Kipf and Welling, ICLR 2017,
https://arxiv.org/abs/1609.02907) propagate over the view graph; a readout pools the nodes; one
linear layer gives the class logits. Layer l computes, with A the weighted adjacency including
self loops and D its degree (row sums):

.. math:: H^{(l+1)} = \\mathrm{ReLU}\\big(D^{-1/2} A D^{-1/2} H^{(l)} W^{(l)} + b^{(l)}\\big)

``use_avg`` (kind ``gmvatr-avg``) takes A from the :class:`learn.classifiers.avg.AngularViewGraph`;
kind ``gmvatr`` is the ablation with the same fully connected graph and every weight 1, which
makes the output independent of the views' order and angles.

The GNN has no batch normalisation, so a graph's logits do not depend on the rest of its batch.
"""

from __future__ import annotations

import torch
from torch import nn

from learn.classifiers._pyg import GCNConv, global_max_pool, global_mean_pool
from learn.classifiers.avg import AngularViewGraph, fully_connected_edges
from learn.core.config import ModelConfig, ModelKind, Pooling
from learn.classifiers.interface import MultiViewClassifier

__all__ = ["GCNStack", "GMVATR"]


class GCNStack(nn.Module):
    """GCNConv layers, a graph readout and a linear classifier.

    Args:
        in_dim: F, node feature size.
        hidden: width of every GCNConv layer.
        layers: number of GCNConv layers.
        class_count: C.
        pooling: graph readout.
        dropout: dropout before the final linear layer.

    Shapes:
        x (V, F), edge_index (2, E), edge_weight (E,), batch (V,) -> logits (G, C)
    """

    def __init__(self, in_dim: int, hidden: int, layers: int, class_count: int,
                 pooling: Pooling = Pooling.MEAN, dropout: float = 0.0) -> None:
        super().__init__()
        # Graph builders already add self loops (the AVG learns their weight), so GCNConv must
        # not add its own.
        widths = [in_dim] + [hidden] * layers
        self.convs = nn.ModuleList(
            GCNConv(w_in, w_out, add_self_loops=False, normalize=True)
            for w_in, w_out in zip(widths[:-1], widths[1:])
        )
        self.pooling = Pooling(pooling)
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Linear(hidden, class_count)

    def node_embeddings(self, x: torch.Tensor, edge_index: torch.Tensor,
                        edge_weight: torch.Tensor | None) -> torch.Tensor:
        """Node states after the last GCNConv layer and its ReLU, [V, hidden]."""
        for conv in self.convs:
            x = torch.relu(conv(x, edge_index, edge_weight))
        return x

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor, edge_weight: torch.Tensor | None,
                batch: torch.Tensor, graph_count: int) -> torch.Tensor:
        x = self.node_embeddings(x, edge_index, edge_weight)
        if self.pooling == Pooling.MEAN:
            pooled = global_mean_pool(x, batch, size=graph_count)
        else:
            pooled = global_max_pool(x, batch, size=graph_count)
        return self.head(self.dropout(pooled))


class GMVATR(MultiViewClassifier):
    """GMVATR with (kind ``gmvatr-avg``) or without (kind ``gmvatr``) the angular view graph.

    Args:
        config: model configuration; ``config.kind`` selects the AVG.

    Shapes:
        classify_features: features (V, F), angles_rad (V,), batch (V,) -> logits (G, C)
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        self.use_avg = config.kind == ModelKind.GMVATR_AVG
        self.avg = AngularViewGraph(config.avg_hidden) if self.use_avg else None
        self.gnn = GCNStack(self.feature_dim, config.gnn_hidden, config.gnn_layers, config.class_count,
                            config.pooling, config.dropout)

    def view_graph(self, angles_rad: torch.Tensor, batch: torch.Tensor,
                   graph_count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The graph the GNN runs on: edge_index [2, E] and edge_weight [E]."""
        if self.avg is not None:
            return self.avg(angles_rad, batch, graph_count)
        edge_index, _ = fully_connected_edges(batch, graph_count)
        return edge_index, torch.ones(edge_index.shape[1], device=angles_rad.device, dtype=angles_rad.dtype)

    def _classify(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                  graph_count: int) -> torch.Tensor:
        edge_index, edge_weight = self.view_graph(angles_rad, batch, graph_count)
        return self.gnn(features, edge_index, edge_weight, batch, graph_count)
