"""The V-QF network and greedy action selection (paper, Sec. III-C): one home for both.

:class:`ViewQNetwork` gives the Q-values of the K + 1 actions (K view slots, then STOP) from the
angular view graph of the captured views. :func:`greedy_action` is the one masked greedy choice
that every user of a trained V-QF makes: the training loop's exploitation step, the batched
rollouts (:func:`greedy_actions`), the policy evaluation (:class:`learn.rl.policies.VQFPolicy`)
and the surveys (``planning.evaluation.classified``). Training is :mod:`learn.rl.dqn`; checkpoints are
:func:`learn.rl.policy_checkpoint.save_policy_checkpoint` / :func:`learn.rl.policy_checkpoint.load_policy_checkpoint`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from learn.classifiers.avg import AngularViewGraph, graph_positions

if TYPE_CHECKING:
    from learn.classifiers.features import DeviceFeatures, FeatureSet

__all__ = [
    "QNetworkConfig",
    "ViewQNetwork",
    "greedy_action",
    "greedy_actions",
    "greedy_padded_actions",
    "greedy_state_actions",
    "masked_q_values",
    "state_q_values",
    "visited_from_slots",
]


@dataclass(frozen=True)
class QNetworkConfig:
    """Shape of a :class:`ViewQNetwork` (stored in its checkpoint)."""

    feature_dim: int
    """F, the frozen encoder's feature size"""
    view_count: int
    """K; the network outputs K + 1 Q-values (K slots, then STOP)"""
    class_count: int
    """C of the frozen classifier"""
    hidden: int = 64
    """GCNConv and first linear layer width"""
    avg_hidden: int = 16
    """edge-MLP hidden width"""
    class_prob_input: bool = False
    """classifier probabilities are a graph-level input"""
    dueling: bool = False
    """dueling head (Wang et al., 2016): Q = V + A - mean_a A instead of one linear output layer"""
    aspect_input: bool = False
    """the target's orientation mod 180 deg in the first contact's frame, estimated from the captured
    views' features (:meth:`ViewQNetwork.set_aspect_readout`), is a graph-level input"""




class ViewQNetwork(nn.Module):
    """Q-values of the K + 1 actions from the angular view graph of the captured views.

    Node i is a captured view: its standardised frozen features x_i and (cos theta_i, sin
    theta_i), theta_i its angle from the first contact. One GCNConv (Kipf and Welling, ICLR 2017)
    runs over the AVG (fully connected with self loops; edge weights
    sigma(MLP([wrap(theta_j - theta_i), i, j])) from this network's own
    :class:`learn.classifiers.avg.AngularViewGraph`, i and j capture positions):

    .. math::
        h_i = \\mathrm{ReLU}\\Big(\\sum_j \\frac{E_{ij}}{\\sqrt{d_i d_j}}
              W [x_j, \\cos\\theta_j, \\sin\\theta_j] + b\\Big)

    Mean and max pooling over the nodes, concatenated with the visited-by-slot mask (and the
    classifier's probabilities, and the aspect estimate, when configured), go through two linear layers:
    ``Q = W_2 ReLU(W_1 g + b_1) + b_2``, K + 1 outputs (slot 0..K-1, STOP). With ``dueling``
    (Wang et al., 2016, https://arxiv.org/abs/1511.06581) the second layer gives advantages A and a
    third linear layer the value V of the same hidden state: ``Q = V + A - mean_a A``.

    With ``aspect_input``, a fixed affine readout of each captured view's raw features (fitted by
    ridge regression on the training table's true aspects, :func:`learn.classifiers.aspect_readout.fit_aspect_readout`,
    and kept as a buffer) estimates the target's aspect a_i mod 180 deg relative to that view's
    heading as the unit vector (cos 2a_i, sin 2a_i). The target's yaw relative to the first
    contact's heading is a_i + theta_i, so each estimate is rotated by 2 theta_i and the vectors are
    averaged over the captured views (the circular mean of the doubled angle; its length says how
    well the views agree). Those two numbers join the graph-level inputs. With K fixed slot angles
    phi_s, the aspect slot s would see is psi - phi_s, and cos 2(psi - phi_s) is linear in
    (cos 2 psi, sin 2 psi): one linear layer can turn the estimate into "which slot sees the target
    broadside" (the cue a sonar operator reads the side from).

    Args:
        config: the shape.

    Shapes:
        features (V, F), angles_rad (V,), batch (V,), visited (G, K), class_probs (G, C) -> (G, K + 1)
    """

    def __init__(self, config: QNetworkConfig) -> None:
        super().__init__()
        self.config = config
        feature_dim, view_count = config.feature_dim, config.view_count
        self.register_buffer("feature_mean", torch.zeros(feature_dim))
        self.register_buffer("feature_scale", torch.ones(feature_dim))
        self.avg = AngularViewGraph(config.avg_hidden)
        # Imported here, not at the top, so that building the CLI (DQNConfig's defaults) does not
        # import torch_geometric.
        from learn.classifiers._pyg import GCNConv

        # The AVG already has self loops, whose weight it learns.
        self.conv = GCNConv(feature_dim + 2, config.hidden, add_self_loops=False, normalize=True)
        graph_inputs = (2 * config.hidden + view_count + (config.class_count if config.class_prob_input else 0)
                        + (2 if config.aspect_input else 0))
        self.fc1 = nn.Linear(graph_inputs, config.hidden)
        self.fc2 = nn.Linear(config.hidden, view_count + 1)
        # The dueling head's state value V(s); fc2 then gives the advantages A(s, a).
        self.value = nn.Linear(config.hidden, 1) if config.dueling else None
        if config.aspect_input:
            # [F + 1, 2]: (cos 2a, sin 2a) = features @ readout[:F] + readout[F]; set before training
            self.register_buffer("aspect_readout", torch.zeros(feature_dim + 1, 2))

    @torch.no_grad()
    def set_feature_statistics(self, features: np.ndarray | torch.Tensor) -> None:
        """Standardise node features with these statistics ([..., F], e.g. the train split's views)."""
        values = torch.as_tensor(np.asarray(features) if not torch.is_tensor(features) else features,
                                 dtype=torch.float32).reshape(-1, self.config.feature_dim)
        self.feature_mean.copy_(values.mean(0))
        self.feature_scale.copy_(values.std(0).clamp(min=1e-3))

    @torch.no_grad()
    def set_aspect_readout(self, readout: np.ndarray | torch.Tensor) -> None:
        """The affine map [F + 1, 2] from a view's raw features to its (cos 2a, sin 2a) (``aspect_input``)."""
        if not self.config.aspect_input:
            raise ValueError("this Q-network takes no aspect estimate (aspect_input is off)")
        values = torch.as_tensor(readout, dtype=torch.float32)
        if values.shape != self.aspect_readout.shape:
            raise ValueError(f"aspect readout must be {tuple(self.aspect_readout.shape)} (got {tuple(values.shape)})")
        self.aspect_readout.copy_(values)

    def fit_aspect_readout(self, data: FeatureSet) -> None:
        """Fit the aspect readout on a table's views and their true aspects (its ``aspect_deg``)."""
        from learn.classifiers.aspect_readout import fit_aspect_readout
        from sonarsim.core.errors import ConfigError

        if data.aspect_deg is None:
            raise ConfigError(f"aspect_input needs the training table's aspects (aspect_deg), which "
                              f"{data.info.get('source', 'the training table')} lacks; export it from a store "
                              "with poses (`learn policy-features` and `learn export-features` write them)",
                              fields=("aspect_input",))
        self.set_aspect_readout(fit_aspect_readout(data.features.reshape(-1, data.feature_dim),
                                                   data.aspect_deg.reshape(-1)))

    def aspect_estimate(self, features: torch.Tensor, angles_rad: torch.Tensor, captured: torch.Tensor) -> torch.Tensor:
        """float32 [G, 2]: the circular mean over the captured views of (cos 2 psi_i, sin 2 psi_i), psi_i
        the target's yaw relative to the first contact's heading as view i estimates it (see the class)."""
        raw = features @ self.aspect_readout[:-1] + self.aspect_readout[-1]  # [G, K, 2], in view i's frame
        unit = raw / raw.norm(dim=2, keepdim=True).clamp(min=1e-6)
        cos2, sin2 = torch.cos(2.0 * angles_rad), torch.sin(2.0 * angles_rad)
        # rotate (cos 2a_i, sin 2a_i) by 2 theta_i: the doubled angle of a_i + theta_i
        rotated = torch.stack([unit[..., 0] * cos2 - unit[..., 1] * sin2, unit[..., 1] * cos2 + unit[..., 0] * sin2], dim=2)
        mask = captured[..., None].to(rotated.dtype)
        return (rotated * mask).sum(1) / mask.sum(1).clamp(min=1)

    def forward(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor, graph_count: int,
                visited: torch.Tensor, class_probs: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values, unmasked, of graphs given as flat node tensors (put in rows, then :meth:`forward_padded`).

        Args:
            features: float32 [V, F], each graph's captured views contiguous, capture order.
            angles_rad: float32 [V], angles from the first contact [rad].
            batch: int64 [V], non-decreasing graph index.
            graph_count: G.
            visited: bool [G, K], captured slots.
            class_probs: float32 [G, C], required when ``config.class_prob_input``.

        Returns:
            float32 [G, K + 1].
        """
        view_count = self.config.view_count
        _, _, positions = graph_positions(batch, graph_count)
        if positions.numel() and int(positions.max()) >= view_count:
            raise ValueError(f"a graph has more than K = {view_count} nodes")
        padded = features.new_zeros(graph_count, view_count, features.shape[1])
        padded[batch, positions] = features
        angles = angles_rad.new_zeros(graph_count, view_count)
        angles[batch, positions] = angles_rad
        captured = torch.zeros(graph_count, view_count, dtype=torch.bool, device=features.device)
        captured[batch, positions] = True
        return self.forward_padded(padded, angles, captured, visited, class_probs)

    def forward_padded(self, features: torch.Tensor, angles_rad: torch.Tensor, captured: torch.Tensor,
                       visited: torch.Tensor, class_probs: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values, unmasked, of graphs given one row of K nodes each.

        With at most K = 6 nodes a graph, the GCNConv is computed as batched K x K matrices,
        ``D^-1/2 E D^-1/2 (X W^T) + b`` with D the in-degree (row sums of E, self loops included),
        which is GCNConv's ``normalize=True`` without added self loops: the same function as its
        message passing (tested), in a few batched products instead of gathers and scatters per edge.

        Args:
            features: float32 [G, K, F], column c = the c-th captured view (padding: any values).
            angles_rad: float32 [G, K], angles from the first contact [rad].
            captured: bool [G, K], columns holding a view (a prefix of each row, at least one).
            visited: bool [G, K], captured slots.
            class_probs: float32 [G, C], required when ``config.class_prob_input``.

        Returns:
            float32 [G, K + 1].
        """
        x = (features - self.feature_mean) / self.feature_scale
        x = torch.cat([x, torch.cos(angles_rad)[..., None], torch.sin(angles_rad)[..., None]], dim=2)
        weights = self.avg.dense_weights(angles_rad, captured)  # [G, i, j]
        degree = weights.sum(2)
        inv_sqrt = torch.where(degree > 0, degree.clamp(min=1e-30).rsqrt(), torch.zeros_like(degree))
        norm = inv_sqrt[:, :, None] * weights * inv_sqrt[:, None, :]
        mask = captured[:, :, None].to(x.dtype)
        # GCNConv's own parameters (its weight and bias), so that checkpoints keep their keys.
        nodes = torch.relu(norm @ self.conv.lin(x) + self.conv.bias) * mask
        mean = nodes.sum(1) / mask.sum(1).clamp(min=1)
        # Node states are ReLU outputs (>= 0) and padding is 0, so padding changes no maximum.
        graph = [mean, nodes.amax(1), visited.float()]
        if self.config.class_prob_input:
            if class_probs is None:
                raise ValueError("this Q-network takes the classifier's probabilities: pass class_probs")
            graph.append(class_probs.float())
        if self.config.aspect_input:
            graph.append(self.aspect_estimate(features, angles_rad, captured))
        hidden = torch.relu(self.fc1(torch.cat(graph, dim=1)))
        if self.value is None:
            return self.fc2(hidden)
        advantage = self.fc2(hidden)
        # Centring the advantages makes V and A identifiable: the mean Q over actions is V(s).
        return self.value(hidden) + advantage - advantage.mean(dim=1, keepdim=True)


def state_q_values(network: ViewQNetwork, data: DeviceFeatures, target: torch.Tensor, rotation: torch.Tensor,
                   slots: torch.Tensor, probs: torch.Tensor | None = None) -> torch.Tensor:
    """Unmasked Q-values [B, K + 1] of B states given as (target, rotation, slots [B, K], probs [B, C])."""
    features, angles, captured = data.gather_padded(target, rotation, slots)
    visited = visited_from_slots(slots, data.view_count)
    return network.forward_padded(features, angles, captured, visited, probs)


def visited_from_slots(slots: torch.Tensor, view_count: int) -> torch.Tensor:
    """bool [B, K] visited-by-slot mask from slots in capture order ([B, K], -1 padded)."""
    visited = torch.zeros(slots.shape[0], view_count + 1, dtype=torch.bool, device=slots.device)
    # Padding (-1) is sent to the extra column K, which is then dropped.
    index = torch.where(slots >= 0, slots, torch.full_like(slots, view_count))
    visited.scatter_(1, index, True)
    return visited[:, :view_count]


def masked_q_values(q_values: torch.Tensor, visited: torch.Tensor) -> torch.Tensor:
    """Q-values [B, K + 1] with captured slots (visited [B, K]) at -inf; STOP is always allowed."""
    invalid = torch.cat([visited, torch.zeros_like(visited[:, :1])], dim=1)
    return q_values.masked_fill(invalid, float("-inf"))


def greedy_action(network: ViewQNetwork, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                  graph_count: int, visited: torch.Tensor, class_probs: torch.Tensor | None = None) -> torch.Tensor:
    """The masked greedy action of G states: the best slot not captured, or STOP (index K).

    Args:
        network: the V-QF network.
        features, angles_rad, batch, graph_count, visited, class_probs: as :meth:`ViewQNetwork.forward`.

    Returns:
        int64 [G], actions in 0..K (K: STOP).
    """
    return masked_q_values(network(features, angles_rad, batch, graph_count, visited, class_probs), visited).argmax(1)


def greedy_padded_actions(network: ViewQNetwork, features: torch.Tensor, angles_rad: torch.Tensor,
                          captured: torch.Tensor, visited: torch.Tensor,
                          class_probs: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`greedy_action` of G states given one row of K nodes each (as :meth:`ViewQNetwork.forward_padded`).

    Returns:
        int64 [G], actions in 0..K (K: STOP).
    """
    return masked_q_values(network.forward_padded(features, angles_rad, captured, visited, class_probs),
                           visited).argmax(1)


def greedy_state_actions(network: ViewQNetwork, data: DeviceFeatures, target: torch.Tensor, rotation: torch.Tensor,
                         slots: torch.Tensor, probs: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`greedy_action` of B states given as (target, rotation, slots [B, K], probs [B, C]): int64 [B]."""
    features, angles, captured = data.gather_padded(target, rotation, slots)
    visited = visited_from_slots(slots, data.view_count)
    return greedy_padded_actions(network, features, angles, captured, visited, probs)


def greedy_actions(network: ViewQNetwork):
    """An action chooser for :func:`learn.rl.rollouts.run_episodes`: the masked greedy action."""

    @torch.no_grad()
    def choose(env, episodes: torch.Tensor) -> torch.Tensor:
        return greedy_state_actions(network, env.data, env.target, env.rotation, env.slots, env.probs)

    return choose
