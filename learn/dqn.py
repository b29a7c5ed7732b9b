"""V-QF, the View-Q Function: a DQN that learns which side to scan (paper, Sec. III-C).

The file reads top to bottom: the configuration (:class:`DQNConfig`), the Q-network
(:class:`ViewQNetwork`), three small helpers (schedule, action mask, random valid actions), the
training loop (:func:`train_dqn`), then checkpoints with provenance and the learning-curve plot.

**What the paper gives.** DQN with experience replay and a separate target network of the same
architecture, "one GCNConv layer then two fully-connected layers", over the angular view graph of
the captured views, the classifier frozen; the reward of :mod:`learn.env`; about 3.5 million
environment steps. **What it does not give, and what we chose** (each a field of
:class:`DQNConfig`): discount gamma = 0.99 (episodes last at most K = 6 steps, so discounting
barely favours stopping earlier; reported returns are undiscounted), Adam, Huber loss, a linear
epsilon schedule, hard target syncs, and 1024 environments stepped in parallel on the device.

**Departures from the paper, all on by default except the last two:**

- *Masking*: Q-values of slots already captured are set to -inf when acting and when
  bootstrapping, so the agent never repeats a view and never learns values for impossible
  actions. The paper's agent could choose a captured slot.
- *Graph-level inputs*: the pooled node embedding is concatenated with the visited-by-slot mask
  before the two linear layers (the mask is what decides which actions exist).
- *Feature standardisation*: node features are standardised with the training split's per-feature
  mean and standard deviation (kept as buffers in the checkpoint).
- *Double DQN* (``double_dqn``, off by default): the online network picks the bootstrap action,
  the target network values it (van Hasselt et al., 2016, https://arxiv.org/abs/1509.06461).
- *Classifier probabilities as input* (``class_prob_input``, off by default): the frozen
  classifier's class probabilities on the captured set join the graph-level inputs; the paper's
  state is the view graph alone.

Model selection uses the validation split only: the greedy policy is evaluated on every (target,
first-view rotation) episode of val every ``eval_every_steps`` steps and at the end, and the
weights with the highest mean val return (ties: higher accuracy) are kept.

A run writes ``NAME.pt`` (weights), ``NAME.json`` (sidecar: config, classifier sha256, data,
seed, commit, device, steps, wall time, val metrics, weights sha256), ``NAME.train-log.csv``
and ``NAME.train-curve.png``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import datetime
import hashlib
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sonarsim.atomic import atomic_write, atomic_write_files, atomic_write_text

from .avg import AngularViewGraph
from .env import (
    BatchClassifier,
    DeviceFeatures,
    EpisodeOutcome,
    FeatureSet,
    VectorViewSelectionEnv,
    ViewReward,
    all_episodes,
    episode_metrics,
    run_episodes,
    visited_from_slots,
)
from .errors import CheckpointError, ConfigError
from .replay import ReplayBuffer, Transitions
from .runtime import resolve_device, seed_everything

__all__ = [
    "POLICY_FORMAT",
    "DQNConfig",
    "LoadedPolicy",
    "QNetworkConfig",
    "TrainedPolicy",
    "ViewQNetwork",
    "evaluate_network",
    "greedy_actions",
    "linear_schedule",
    "load_policy_checkpoint",
    "masked_q_values",
    "plot_learning_curves",
    "random_valid_actions",
    "save_policy_checkpoint",
    "state_q_values",
    "train_dqn",
]

POLICY_FORMAT = "learn.vqf/1"
"""Format tag of V-QF checkpoints (weights and sidecar)."""


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DQNConfig:
    """One V-QF training run. Step counts are environment steps summed over all environments."""

    total_steps: int = 3_500_000
    """environment steps to train for (paper: about 3.5 million)"""
    env_count: int = 1024
    """environments stepped in parallel; one iteration = env_count environment steps"""
    buffer_size: int = 1_000_000
    """replay capacity [transitions]; a few hundred iterations of experience at 1024 envs"""
    batch_size: int = 1024
    """transitions per gradient step"""
    updates_per_iteration: int = 4
    """gradient steps per iteration, so batch_size * updates / env_count transitions are
    replayed per transition collected (4 at the defaults)"""
    learning_rate: float = 5e-4
    """Adam step size"""
    gamma: float = 0.99
    """discount; episodes last at most K steps, so this barely changes the objective"""
    target_sync_steps: int = 40_000
    """environment steps between target-network updates (about 40 iterations at 1024 envs)"""
    tau: float = 1.0
    """target update target <- tau * online + (1 - tau) * target (1: hard copy)"""
    start_epsilon: float = 1.0
    """exploration probability at the start"""
    end_epsilon: float = 0.05
    """exploration probability after the linear decay"""
    exploration_fraction: float = 0.4
    """fraction of total_steps over which epsilon decays linearly"""
    learning_starts: int = 50_000
    """environment steps of purely random actions before learning starts"""
    max_grad_norm: float = 10.0
    """gradient clipping (global L2 norm; 0 disables)"""
    double_dqn: bool = False
    """Double DQN targets (online network picks, target network values)"""
    hidden: int = 64
    """width of the GCNConv layer and of the first linear layer"""
    avg_hidden: int = 16
    """hidden width of the Q-network's own angular-view-graph edge MLP"""
    class_prob_input: bool = False
    """give the Q-network the frozen classifier's probabilities on the captured set (not in the paper)"""
    all_rotations: bool = True
    """every physical view may be the first contact (K episodes per target); False: view 0 only"""
    reward: ViewReward = field(default_factory=ViewReward)
    """reward values (paper: +10 / -10 / -1)"""
    log_every_steps: int = 50_000
    """environment steps between training-log rows"""
    eval_every_steps: int = 250_000
    """environment steps between greedy evaluations on the validation split"""
    seed: int = 0
    """seed of random, numpy, torch and the environments"""
    device: str = "cpu"
    """torch device, e.g. cpu or cuda"""
    time_limit_s: float | None = None
    """stop at the first iteration past this wall time [s], log and evaluate once more and keep
    the best policy so far (None: run every step); the sidecar records the steps actually taken"""
    progress: bool = True
    """show a progress bar"""

    def __post_init__(self) -> None:
        if isinstance(self.reward, dict):
            object.__setattr__(self, "reward", ViewReward(**self.reward))
        positive = ("total_steps", "env_count", "buffer_size", "batch_size", "updates_per_iteration",
                    "target_sync_steps", "log_every_steps", "eval_every_steps", "hidden", "avg_hidden")
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be >= 1 (got {getattr(self, name)})")
        if self.env_count > self.buffer_size:
            raise ConfigError(f"buffer_size ({self.buffer_size}) must hold at least one iteration "
                              f"(env_count = {self.env_count})")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ConfigError(f"time limit must be > 0 seconds (got {self.time_limit_s})")
        if not math.isfinite(self.learning_rate) or self.learning_rate <= 0:
            raise ConfigError(f"--lr must be a finite number > 0 (got {self.learning_rate})")
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in [0, 1] (got {self.gamma})")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"tau must be in (0, 1] (got {self.tau})")
        for name in ("start_epsilon", "end_epsilon", "exploration_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1] (got {getattr(self, name)})")
        if self.learning_starts < 0 or self.max_grad_norm < 0:
            raise ConfigError("learning_starts and max_grad_norm must be >= 0")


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


# ---------------------------------------------------------------------------------------------
# The Q-network
# ---------------------------------------------------------------------------------------------


class ViewQNetwork(nn.Module):
    """Q-values of the K + 1 actions from the angular view graph of the captured views.

    Node i is a captured view: its standardised frozen features x_i and (cos theta_i, sin
    theta_i), theta_i its angle from the first contact. One GCNConv (Kipf and Welling, ICLR 2017)
    runs over the AVG (fully connected with self loops; edge weights
    sigma(MLP([wrap(theta_j - theta_i), i, j])) from this network's own
    :class:`learn.avg.AngularViewGraph`, i and j capture positions):

    .. math::
        h_i = \\mathrm{ReLU}\\Big(\\sum_j \\frac{E_{ij}}{\\sqrt{d_i d_j}}
              W [x_j, \\cos\\theta_j, \\sin\\theta_j] + b\\Big)

    Mean and max pooling over the nodes, concatenated with the visited-by-slot mask (and the
    classifier's probabilities when configured), go through two linear layers:
    ``Q = W_2 ReLU(W_1 g + b_1) + b_2``, K + 1 outputs (slot 0..K-1, STOP).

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
        from torch_geometric.nn import GCNConv

        # The AVG already has self loops, whose weight it learns.
        self.conv = GCNConv(feature_dim + 2, config.hidden, add_self_loops=False, normalize=True)
        graph_inputs = 2 * config.hidden + view_count + (config.class_count if config.class_prob_input else 0)
        self.fc1 = nn.Linear(graph_inputs, config.hidden)
        self.fc2 = nn.Linear(config.hidden, view_count + 1)

    @torch.no_grad()
    def set_feature_statistics(self, features: np.ndarray | torch.Tensor) -> None:
        """Standardise node features with these statistics ([..., F], e.g. the train split's views)."""
        values = torch.as_tensor(np.asarray(features) if not torch.is_tensor(features) else features,
                                 dtype=torch.float32).reshape(-1, self.config.feature_dim)
        self.feature_mean.copy_(values.mean(0))
        self.feature_scale.copy_(values.std(0).clamp(min=1e-3))

    def forward(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor, graph_count: int,
                visited: torch.Tensor, class_probs: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values, unmasked.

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
        x = (features - self.feature_mean) / self.feature_scale
        x = torch.cat([x, torch.cos(angles_rad)[:, None], torch.sin(angles_rad)[:, None]], dim=1)
        edge_index, edge_weight = self.avg(angles_rad, batch, graph_count)
        nodes = torch.relu(self.conv(x, edge_index, edge_weight))
        graph = [*_mean_max_pool(nodes, batch, graph_count), visited.float()]
        if self.config.class_prob_input:
            if class_probs is None:
                raise ValueError("this Q-network takes the classifier's probabilities: pass class_probs")
            graph.append(class_probs.float())
        return self.fc2(torch.relu(self.fc1(torch.cat(graph, dim=1))))


def _mean_max_pool(nodes: torch.Tensor, batch: torch.Tensor, graph_count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-graph mean and max of node states [V, H] -> ([G, H], [G, H]); every graph has a node."""
    counts = torch.zeros(graph_count, device=nodes.device, dtype=nodes.dtype).index_add_(
        0, batch, torch.ones_like(batch, dtype=nodes.dtype))
    mean = torch.zeros(graph_count, nodes.shape[1], device=nodes.device, dtype=nodes.dtype).index_add_(
        0, batch, nodes) / counts.clamp(min=1)[:, None]
    # Node states are ReLU outputs (>= 0), so starting the max from 0 changes nothing.
    maximum = torch.zeros_like(mean).scatter_reduce(0, batch[:, None].expand_as(nodes), nodes, reduce="amax")
    return mean, maximum


def state_q_values(network: ViewQNetwork, data: DeviceFeatures, target: torch.Tensor, rotation: torch.Tensor,
                   slots: torch.Tensor, probs: torch.Tensor | None = None) -> torch.Tensor:
    """Unmasked Q-values [B, K + 1] of B states given as (target, rotation, slots [B, K], probs [B, C])."""
    features, angles, batch = data.gather_nodes(target, rotation, slots)
    visited = visited_from_slots(slots, data.view_count)
    return network(features, angles, batch, slots.shape[0], visited, probs)


# ---------------------------------------------------------------------------------------------
# Small pure helpers
# ---------------------------------------------------------------------------------------------


def linear_schedule(start: float, end: float, duration: float, t: float) -> float:
    """``start`` at t = 0, linearly to ``end`` at t = duration, then ``end``."""
    if duration <= 0:
        return end
    return start + (end - start) * min(t / duration, 1.0)


def masked_q_values(q_values: torch.Tensor, visited: torch.Tensor) -> torch.Tensor:
    """Q-values [B, K + 1] with captured slots (visited [B, K]) at -inf; STOP is always allowed."""
    invalid = torch.cat([visited, torch.zeros_like(visited[:, :1])], dim=1)
    return q_values.masked_fill(invalid, float("-inf"))


def random_valid_actions(visited: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One action per row, uniform over the slots not captured (visited [B, K]) and STOP: int64 [B]."""
    weights = torch.cat([(~visited).float(), torch.ones_like(visited[:, :1], dtype=torch.float32)], dim=1)
    return torch.multinomial(weights, 1, generator=generator).squeeze(1)


def greedy_actions(network: ViewQNetwork):
    """An action chooser for :func:`learn.env.run_episodes`: the masked greedy action."""

    @torch.no_grad()
    def choose(env: VectorViewSelectionEnv, episodes: torch.Tensor) -> torch.Tensor:
        q_values = state_q_values(network, env.data, env.target, env.rotation, env.slots, env.probs)
        return masked_q_values(q_values, env.visited).argmax(1)

    return choose


def evaluate_network(network: ViewQNetwork, data: DeviceFeatures, classifier: BatchClassifier, targets: np.ndarray,
                     rotations: np.ndarray, *,
                     reward: ViewReward = ViewReward()) -> tuple[dict[str, Any], EpisodeOutcome]:
    """Greedy-policy metrics (:func:`learn.env.episode_metrics`) and outcomes on fixed episodes."""
    was_training = network.training
    network.eval()
    outcome = run_episodes(data, classifier, targets, rotations, greedy_actions(network), device=data.device,
                           reward=reward)
    network.train(was_training)
    return episode_metrics(outcome, network.config.class_count), outcome


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


class TrainedPolicy(NamedTuple):
    """What :func:`train_dqn` returns."""

    path: Path
    """the checkpoint weights file"""
    network: ViewQNetwork
    """the selected (best validation) network, eval mode"""
    val_metrics: dict[str, Any]
    """its validation metrics"""
    log_rows: list[dict[str, Any]]
    """the training log (also in NAME.train-log.csv)"""


def _td_loss(q_network: ViewQNetwork, target_network: ViewQNetwork, data: DeviceFeatures, batch: Transitions,
             cfg: DQNConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Huber loss of Q(s, a) against r + gamma (1 - done) max_a' Q_target(s', a') over valid a'."""
    probs = batch.probs if q_network.config.class_prob_input else None
    next_probs = batch.next_probs if q_network.config.class_prob_input else None
    q_taken = state_q_values(q_network, data, batch.target, batch.rotation, batch.slots, probs)
    q_taken = q_taken.gather(1, batch.action[:, None]).squeeze(1)
    with torch.no_grad():
        next_visited = visited_from_slots(batch.next_slots, data.view_count)
        next_target = masked_q_values(
            state_q_values(target_network, data, batch.target, batch.rotation, batch.next_slots, next_probs),
            next_visited)
        if cfg.double_dqn:
            next_online = masked_q_values(
                state_q_values(q_network, data, batch.target, batch.rotation, batch.next_slots, next_probs),
                next_visited)
            next_value = next_target.gather(1, next_online.argmax(1, keepdim=True)).squeeze(1)
        else:
            next_value = next_target.max(1).values  # finite: STOP is always valid
        # Terminal transitions do not bootstrap; where() also keeps a terminal -inf out of the sum.
        bootstrap = torch.where(batch.done, torch.zeros_like(next_value), cfg.gamma * next_value)
        td_target = batch.reward + bootstrap
    return F.smooth_l1_loss(q_taken, td_target), q_taken.detach().mean()


def train_dqn(cfg: DQNConfig, train_data: FeatureSet, val_data: FeatureSet, classifier: Any, *,
              out_path: str | Path, provenance: dict[str, Any] | None = None) -> TrainedPolicy:
    """Train V-QF on precomputed features and save the best-on-validation checkpoint.

    Args:
        cfg: the run's configuration.
        train_data: features of the training split (episodes are drawn from it).
        val_data: features of the validation split (model selection only).
        classifier: the frozen classifier (:class:`learn.frozen.FrozenClassifier`, a model, or
            anything :class:`learn.env.BatchClassifier` accepts).
        out_path: checkpoint weights file (.pt); sidecar, log and curve go beside it.
        provenance: extra JSON-ready facts for the sidecar (e.g. the classifier's path and hash).

    Returns:
        The checkpoint path, the selected network, its val metrics and the log.
    """
    from tqdm import tqdm

    from .checkpoint import device_description, finite_loss, git_commit

    started = time.perf_counter()
    device = resolve_device(cfg.device)
    seed_everything(cfg.seed)
    generator = torch.Generator(device=device)
    generator.manual_seed(cfg.seed)
    if train_data.view_count != val_data.view_count or train_data.feature_dim != val_data.feature_dim:
        raise ConfigError(f"train features [*, {train_data.view_count}, {train_data.feature_dim}] and val features "
                          f"[*, {val_data.view_count}, {val_data.feature_dim}] differ in K or F")
    classify = BatchClassifier(classifier, device)
    train_features, val_features = DeviceFeatures(train_data, device), DeviceFeatures(val_data, device)
    env = VectorViewSelectionEnv(train_features, classify, env_count=cfg.env_count, device=device, reward=cfg.reward,
                                 all_rotations=cfg.all_rotations, seed=cfg.seed)
    env.reset()
    view_count, class_count = train_data.view_count, int(env.probs.shape[1])
    network_config = QNetworkConfig(train_data.feature_dim, view_count, class_count, cfg.hidden, cfg.avg_hidden,
                                    cfg.class_prob_input)
    q_network = ViewQNetwork(network_config)
    q_network.set_feature_statistics(train_data.features)
    q_network.to(device)
    target_network = copy.deepcopy(q_network)
    target_network.requires_grad_(False)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=cfg.learning_rate)
    replay = ReplayBuffer(cfg.buffer_size, view_count, class_count if cfg.class_prob_input else 0, device)
    val_targets, val_rotations = all_episodes(val_data, all_rotations=cfg.all_rotations)

    iterations = math.ceil(cfg.total_steps / cfg.env_count)
    sync_every = max(1, round(cfg.target_sync_steps / cfg.env_count))
    decay_steps = cfg.exploration_fraction * cfg.total_steps
    log_rows: list[dict[str, Any]] = []
    best: dict[str, Any] = {"key": (-math.inf, -math.inf), "state": None, "metrics": None, "step": 0}
    # Window sums stay on the device so that the loop does not wait on the GPU between log rows.
    zero = torch.zeros((), device=device)
    window = {"episodes": zero.clone(), "return": zero.clone(), "correct": zero.clone(), "views": zero.clone(),
              "loss": zero.clone(), "q": zero.clone(), "updates": 0}
    next_log, next_eval, window_started = cfg.log_every_steps, cfg.eval_every_steps, time.perf_counter()
    last_log_step = 0

    def evaluate(step: int) -> None:
        metrics, _ = evaluate_network(q_network, val_features, classify, val_targets, val_rotations,
                                      reward=cfg.reward)
        log_rows.append({"step": step, "split": "val", "episodes": metrics["episode_count"],
                         "return": metrics["mean_reward"], "accuracy": metrics["accuracy"],
                         "macro_recall": metrics["macro_recall"], "views": metrics["average_views"],
                         "wall_s": time.perf_counter() - started})
        key = (metrics["mean_reward"], metrics["accuracy"])
        if key > best["key"]:
            best.update(key=key, metrics=metrics, step=step,
                        state={k: v.detach().cpu().clone() for k, v in q_network.state_dict().items()})

    bar = tqdm(total=iterations * cfg.env_count, unit="step", unit_scale=True, disable=not cfg.progress,
               desc="train-policy")
    steps_done = gradient_steps = 0
    for iteration in range(iterations):
        # ALGO LOGIC: act epsilon-greedily in every environment, among the slots not captured
        epsilon = linear_schedule(cfg.start_epsilon, cfg.end_epsilon, decay_steps, steps_done)
        if steps_done < cfg.learning_starts:
            epsilon = 1.0
        # The step updates the state in place (and auto-resets finished episodes): copy it first.
        target, rotation, slots, probs = env.target.clone(), env.rotation.clone(), env.slots.clone(), env.probs.clone()
        with torch.no_grad():
            q_values = state_q_values(q_network, train_features, target, rotation, slots,
                                      probs if cfg.class_prob_input else None)
            greedy = masked_q_values(q_values, env.visited).argmax(1)
        explore = torch.rand(cfg.env_count, device=device, generator=generator) < epsilon
        actions = torch.where(explore, random_valid_actions(env.visited, generator), greedy)
        step = env.step(actions)
        replay.add(target, rotation, slots, probs, actions, step.reward, step.next_slots, step.next_probs, step.done)
        done = step.done.float()
        window["episodes"] += done.sum()
        window["return"] += (step.episode_return * done).sum()
        window["correct"] += (step.correct.float() * done).sum()
        window["views"] += (step.next_count.float() * done).sum()
        steps_done += cfg.env_count

        # ALGO LOGIC: learn from replay; sync the target network
        if steps_done > cfg.learning_starts:
            for _ in range(cfg.updates_per_iteration):
                batch = replay.sample(cfg.batch_size, generator)
                loss, q_mean = _td_loss(q_network, target_network, train_features, batch, cfg)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm > 0:
                    nn.utils.clip_grad_norm_(q_network.parameters(), cfg.max_grad_norm)
                optimizer.step()
                window["loss"] += loss.detach()
                window["q"] += q_mean
                window["updates"] += 1
                gradient_steps += 1
        if (iteration + 1) % sync_every == 0:
            with torch.no_grad():
                for online, target in zip(q_network.parameters(), target_network.parameters()):
                    target.lerp_(online, cfg.tau)

        # Logging and validation (the only places that wait for the device)
        out_of_time = cfg.time_limit_s is not None and time.perf_counter() - started > cfg.time_limit_s
        if steps_done >= next_log or iteration == iterations - 1 or out_of_time:
            now = time.perf_counter()
            episodes = max(window["episodes"].item(), 1.0)
            updates = max(window["updates"], 1)
            row = {"step": steps_done, "split": "train", "episodes": int(window["episodes"].item()),
                   "return": window["return"].item() / episodes, "accuracy": window["correct"].item() / episodes,
                   "views": window["views"].item() / episodes, "epsilon": epsilon,
                   "loss": finite_loss(window["loss"].item(), f"step {steps_done}") / updates if window["updates"] else float("nan"),
                   "q_mean": window["q"].item() / updates if window["updates"] else float("nan"),
                   "steps_per_s": (steps_done - last_log_step) / max(now - window_started, 1e-9),
                   "wall_s": now - started}
            log_rows.append(row)
            bar.set_postfix(ret=f"{row['return']:.2f}", acc=f"{row['accuracy']:.3f}", views=f"{row['views']:.2f}",
                            eps=f"{epsilon:.2f}")
            for key in ("episodes", "return", "correct", "views", "loss", "q"):
                window[key].zero_()
            window["updates"], window_started, last_log_step = 0, now, steps_done
            while next_log <= steps_done:
                next_log += cfg.log_every_steps
        if steps_done >= next_eval or iteration == iterations - 1 or out_of_time:
            evaluate(steps_done)
            while next_eval <= steps_done:
                next_eval += cfg.eval_every_steps
        bar.update(cfg.env_count)
        if out_of_time:
            tqdm.write(f"time limit of {cfg.time_limit_s:g} s reached after {steps_done:,} of "
                       f"{iterations * cfg.env_count:,} steps")
            break
    bar.close()

    q_network.load_state_dict(best["state"])
    q_network.eval()
    wall_s = time.perf_counter() - started
    out_path = Path(out_path)
    sidecar = {
        "policy": "v-qf",
        "dqn_config": _plain(dataclasses.asdict(cfg)),
        "network_config": dataclasses.asdict(network_config),
        "data": {"train": _data_info(train_data), "val": _data_info(val_data)},
        "seed": cfg.seed,
        "commit": git_commit(),
        "device": device_description(device),
        "torch": torch.__version__,
        "environment_steps": steps_done,
        "gradient_steps": gradient_steps,
        "wall_time_s": round(wall_s, 2),
        "selected_step": best["step"],
        "val_metrics": best["metrics"],
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        **(provenance or {}),
    }
    save_policy_checkpoint(q_network, out_path, provenance=sidecar)
    _write_log(log_rows, out_path.with_suffix(".train-log.csv"))
    title = f"V-QF {out_path.stem}: {steps_done:,} steps, {wall_s:.0f} s, {device_description(device)}"
    try:
        plot_learning_curves(log_rows, out_path.with_suffix(".train-curve.png"), title=title)
    except ImportError:  # a GPU machine without matplotlib: `python -m learn replot` draws it later from the CSV
        print(f"matplotlib is not installed: skipped {out_path.with_suffix('.train-curve.png')}")
    return TrainedPolicy(out_path, q_network, best["metrics"], log_rows)


def _plain(value: Any) -> Any:
    """JSON-ready copy of nested dataclass dicts."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _data_info(data: FeatureSet) -> dict[str, Any]:
    return {"target_count": data.target_count, "view_count": data.view_count, "feature_dim": data.feature_dim,
            "class_names": list(data.class_names), **data.info}


_LOG_COLUMNS = ("step", "split", "episodes", "return", "accuracy", "macro_recall", "views", "epsilon", "loss",
                "q_mean", "steps_per_s", "wall_s")


def _write_log(rows: list[dict[str, Any]], path: Path) -> None:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=_LOG_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, text.getvalue())


# ---------------------------------------------------------------------------------------------
# Checkpoints with provenance
# ---------------------------------------------------------------------------------------------


class LoadedPolicy(NamedTuple):
    """A loaded, verified V-QF checkpoint."""

    network: ViewQNetwork
    """eval mode, on the requested device"""
    sidecar: dict[str, Any]
    """provenance"""
    path: Path
    """the weights file"""


def save_policy_checkpoint(network: ViewQNetwork, path: str | Path, *, provenance: dict[str, Any]) -> Path:
    """Write ``path`` (float32 weights) and its sidecar ``NAME.json`` with the weights' sha256.

    (``learn.checkpoint``'s helpers are imported inside the functions that use them: importing
    them loads torchvision, which the CLI's parser, which reads :class:`DQNConfig`, does not need.)

    Args:
        network: the Q-network.
        path: weights file (.pt); parent folders are created.
        provenance: JSON-ready facts for the sidecar.

    Returns:
        The weights path.
    """
    from .checkpoint import refuse_non_finite, sidecar_path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    network_config = dataclasses.asdict(network.config)
    state = {k: v.detach().cpu().float().clone() for k, v in network.state_dict().items()}
    refuse_non_finite(state, path)
    buffer = io.BytesIO()  # through a buffer: the bytes (and hash) do not depend on the file name
    torch.save({"format": POLICY_FORMAT, "network_config": network_config, "state_dict": state}, buffer)
    weights = buffer.getvalue()
    sidecar = {"format": POLICY_FORMAT, "weights_file": path.name, "weights_sha256": hashlib.sha256(weights).hexdigest(),
               "weights_bytes": len(weights), **provenance, "network_config": network_config}
    text = json.dumps(sidecar, indent=2, default=str) + "\n"
    atomic_write_files({path: weights, sidecar_path(path): text.encode()})  # the pair changes together
    return path


def load_policy_checkpoint(path: str | Path, *, device: torch.device | str = "cpu") -> LoadedPolicy:
    """Load and verify a V-QF checkpoint (weights ``NAME.pt`` or sidecar ``NAME.json``).

    Raises:
        CheckpointError: missing files, wrong format, a weights hash that does not match the
            sidecar (corrupted or replaced), or weights that do not fit the network.
    """
    from .checkpoint import check_sidecar_fields, load_sidecar_json, load_verified_payload

    path = Path(path)
    side, sidecar = load_sidecar_json(path, what="policy", kind="a V-QF checkpoint")
    if not isinstance(sidecar, dict) or sidecar.get("format") != POLICY_FORMAT:
        found = sidecar.get("format") if isinstance(sidecar, dict) else None
        hint = " (that is a classifier checkpoint; pass a V-QF policy)" if found == "learn.checkpoint/1" else ""
        raise CheckpointError(f"{side} is not a {POLICY_FORMAT} policy sidecar{hint}")
    check_sidecar_fields(side, sidecar, {"weights_file": str, "weights_sha256": str, "network_config": dict})
    weights = side.with_name(sidecar["weights_file"]) if path.suffix == ".json" else path
    payload = load_verified_payload(weights, sidecar, what="policy", file_format=POLICY_FORMAT)
    if payload.get("network_config") != sidecar.get("network_config"):
        raise CheckpointError(f"policy {weights}: network config in the weights does not match its sidecar")
    try:
        network = ViewQNetwork(QNetworkConfig(**payload["network_config"]))
        network.load_state_dict(payload["state_dict"], strict=True)
    except (TypeError, RuntimeError, KeyError) as exc:
        raise CheckpointError(f"policy {weights} does not fit a V-QF network ({type(exc).__name__})") from None
    return LoadedPolicy(network.to(device).eval(), sidecar, weights)


# ---------------------------------------------------------------------------------------------
# Learning curves
# ---------------------------------------------------------------------------------------------


def plot_learning_curves(rows: list[dict[str, Any]], path: str | Path, *, title: str = "V-QF") -> Path:
    """Plot return, accuracy, views per target (train epsilon-greedy and val greedy) and loss.

    Args:
        rows: log rows as written by :func:`train_dqn`.
        path: PNG to write.
        title: figure title.

    Returns:
        The PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [r for r in rows if r["split"] == "train"]
    val = [r for r in rows if r["split"] == "val"]
    figure, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [("return", "mean return per episode"), ("accuracy", "accuracy at STOP"),
              ("views", "views per target")]
    for axis, (key, label) in zip(axes.flat, panels):
        axis.plot([r["step"] for r in train], [r[key] for r in train], label="train (epsilon-greedy)", lw=1)
        axis.plot([r["step"] for r in val], [r[key] for r in val], "o-", label="val (greedy)", ms=3)
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    loss_axis = axes[1, 1]
    loss_axis.plot([r["step"] for r in train], [r.get("loss", float("nan")) for r in train], color="C3", lw=1)
    loss_axis.set_ylabel("Huber TD loss", color="C3")
    loss_axis.grid(alpha=0.3)
    epsilon_axis = loss_axis.twinx()
    epsilon_axis.plot([r["step"] for r in train], [r.get("epsilon", float("nan")) for r in train], color="C2", lw=1)
    epsilon_axis.set_ylabel("epsilon", color="C2")
    for axis in axes[1]:
        axis.set_xlabel("environment steps")
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    path = Path(path)
    atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(figure)
    return path
