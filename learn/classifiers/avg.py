"""The angular view graph (AVG) of the paper, Sec. III-B.1.

For the k captured views of one target, the AVG is fully connected, self loops included, with
edge weights from the views' angle offsets and their slots within the graph:

.. math::
    E_{ij} = \\phi(\\theta_i, \\theta_j)
           = \\sigma\\big(\\mathrm{MLP}([\\angle e^{\\,i(\\theta_j - \\theta_i)},\\ i,\\ j])\\big)

``i`` and ``j`` are the views' positions within their own graph (capture order, 0 = first
captured view). They are never batch-global node indices: the authors' code fed those after
batching, so an edge's weight depended on where its graph sat in the batch. The wrapped angle
difference is in (-pi, pi] [rad].

Edge convention (as in PyG): ``edge_index[0]`` is the source j, ``edge_index[1]`` the target i,
and GCNConv aggregates at i the messages from j weighted by E_ij.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["AngularViewGraph", "fully_connected_edges", "graph_positions", "wrap_angle_rad"]

_WRAP_TOLERANCE_RAD = 1e-4
"""Differences within this of +-pi all map to +pi, so opposite views get one value whatever the
rounding of their absolute angles."""


def wrap_angle_rad(angle_rad: torch.Tensor) -> torch.Tensor:
    """Wrap angles to (-pi, pi], i.e. the phase of exp(i * angle).

    Args:
        angle_rad: any shape [rad].

    Returns:
        Same shape, in (-pi, pi].
    """
    wrapped = torch.remainder(angle_rad, 2.0 * math.pi)  # [0, 2*pi)
    wrapped = torch.where(wrapped > math.pi + _WRAP_TOLERANCE_RAD, wrapped - 2.0 * math.pi, wrapped)
    return wrapped.clamp(max=math.pi)


def graph_positions(batch: torch.Tensor, graph_count: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sizes, first rows and within-graph positions of batched graphs.

    Args:
        batch: int64 [V], non-decreasing graph index of each node.
        graph_count: G.

    Returns:
        counts: int64 [G], nodes per graph.
        ptr: int64 [G], row of each graph's first node.
        positions: int64 [V], each node's position within its graph (0 = first).
    """
    # index_add_ rather than bincount: bincount reads max(batch) on the host, a device sync per call
    counts = torch.zeros(graph_count, dtype=torch.long, device=batch.device).index_add_(0, batch, torch.ones_like(batch))
    ptr = torch.cumsum(counts, 0) - counts
    positions = torch.arange(batch.shape[0], device=batch.device) - ptr[batch]
    return counts, ptr, positions


def fully_connected_edges(batch: torch.Tensor, graph_count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """All ordered node pairs within each graph, self loops included.

    Args:
        batch: int64 [V], non-decreasing graph index of each node.
        graph_count: G.

    Returns:
        edge_index: int64 [2, sum_g n_g^2], rows (source, target).
        positions: int64 [V], each node's position within its graph.
    """
    counts, ptr, positions = graph_positions(batch, graph_count)
    node_count = batch.shape[0]
    per_node = counts[batch]  # each node sends to every node of its graph
    nodes = torch.arange(node_count, device=batch.device)
    source = torch.repeat_interleave(nodes, per_node)
    edge_count = source.shape[0]
    # output_size known: this repeat needs no second device sync (the first one sized the edges)
    block_start = torch.repeat_interleave(torch.cumsum(per_node, 0) - per_node, per_node, output_size=edge_count)
    target = ptr[batch[source]] + (torch.arange(edge_count, device=batch.device) - block_start)
    return torch.stack([source, target]), positions


def _mlp_inputs(delta_rad: torch.Tensor, target_position: torch.Tensor, source_position: torch.Tensor) -> torch.Tensor:
    """The edge MLP's input [..., 3] of edges j -> i: (wrap(theta_j - theta_i), i, j), any leading shape."""
    return torch.stack([delta_rad, target_position, source_position], dim=-1)


class AngularViewGraph(nn.Module):
    """Edge weights from wrapped angle differences [rad] and within-graph slots.

    The MLP has two fully connected layers, ReLU between them, and a final sigmoid so weights are
    in (0, 1).

    Args:
        hidden: width of the MLP's hidden layer.

    Shapes:
        angles_rad (V,), batch (V,) -> edge_index (2, sum_g n_g^2), edge_weight (sum_g n_g^2,)
    """

    def __init__(self, hidden: int = 16) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(3, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    @staticmethod
    def edge_inputs(angles_rad: torch.Tensor, edge_index: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """MLP inputs [E, 3]: (wrap(theta_j - theta_i), i, j) for each edge j -> i."""
        source, target = edge_index
        delta = wrap_angle_rad(angles_rad[source] - angles_rad[target])
        return _mlp_inputs(delta, positions[target].to(delta.dtype), positions[source].to(delta.dtype))

    def dense_weights(self, angles_rad: torch.Tensor, captured: torch.Tensor) -> torch.Tensor:
        """The AVG of padded view sets as weight matrices: the same E_ij as :meth:`forward`.

        Args:
            angles_rad: float [B, K], column c = the c-th captured view's angle [rad].
            captured: bool [B, K], columns holding a view (a prefix of each row).

        Returns:
            float [B, K, K], [b, i, j] = E_ij, the weight of the edge j -> i; 0 where i or j is padding.
        """
        view_count = angles_rad.shape[1]
        delta = wrap_angle_rad(angles_rad[:, None, :] - angles_rad[:, :, None])  # [b, i, j] = theta_j - theta_i
        position = torch.arange(view_count, device=angles_rad.device, dtype=delta.dtype)
        inputs = _mlp_inputs(delta, position[None, :, None].expand_as(delta), position[None, None, :].expand_as(delta))
        weights = torch.sigmoid(self.mlp(inputs)).squeeze(-1)
        return weights * (captured[:, :, None] & captured[:, None, :])

    def forward(
        self, angles_rad: torch.Tensor, batch: torch.Tensor, graph_count: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Build the AVG of every graph in a batch.

        Args:
            angles_rad: float [V], each view's angle [rad].
            batch: int64 [V], non-decreasing graph index; row order within a graph = capture order.
            graph_count: G.

        Returns:
            edge_index: int64 [2, E], fully connected within graphs, self loops included.
            edge_weight: float [E], in (0, 1).
        """
        edge_index, positions = fully_connected_edges(batch, graph_count)
        inputs = self.edge_inputs(angles_rad, edge_index, positions)
        return edge_index, torch.sigmoid(self.mlp(inputs)).squeeze(-1)
