"""V-QF, the View-Q Function: a DQN that learns which side to scan (paper, Sec. III-C).

The file reads top to bottom: the configuration (:class:`DQNConfig`), small pure helpers
(schedules, random valid actions, the TD loss), then the training loop (:func:`train_dqn`, which
runs :func:`train_runs`, the loop of one run or of a group, :mod:`learn.rl.dqn_group`). The
Q-network and greedy action selection are :mod:`learn.rl.vqf`, n-step returns :mod:`learn.rl.nstep`,
the plateau rule :mod:`learn.core.stopping`, what a finished run writes :func:`learn.rl.dqn_log.save_run`, the
checkpoints :func:`learn.rl.policy_checkpoint.save_policy_checkpoint` / :func:`learn.rl.policy_checkpoint.load_policy_checkpoint`,
the learning-curve plot :func:`learn.core.plots.plot_learning_curves`.

**What the paper gives.** DQN with experience replay and a separate target network of the same
architecture, "one GCNConv layer then two fully-connected layers", over the angular view graph of
the captured views, the classifier frozen; the reward of :mod:`learn.rl.env`; about 3.5 million
environment steps. **What it does not give, and what we chose** (each a field of
:class:`DQNConfig`): discount gamma = 0.99 (episodes last at most K = 6 steps; reported returns
are undiscounted), Adam, Huber loss, hard target syncs, 256 environments stepped in parallel on the
device with 8 gradient steps per iteration, so that the paper's 3.5 M environment steps give
about 10^5 gradient steps (8 replays of every transition at batch 1024 / 256 envs x 8 = 32).

**Training to convergence.** Exploration decays linearly over a fixed number of environment steps
after ``learning_starts`` (``exploration_steps``), not over a fraction of the planned total, so
the schedule does not depend on how long the run is planned to be. The run ends at the first of:
its budget (``total_steps`` environment steps, or ``gradient_steps`` gradient steps when given), a
plateau of the greedy validation return (``plateau_patience`` evaluations without a rise above
``plateau_min_delta``, counted only once exploration has reached its end value), or its time
limit. The sidecar records the steps run, the schedule and the stopping reason.

**Departures from the paper, all on by default except the options:**

- *Masking*: Q-values of slots already captured are set to -inf when acting and when
  bootstrapping, so the agent never repeats a view and never learns values for impossible
  actions. The paper's agent could choose a captured slot.
- *Graph-level inputs*: the pooled node embedding is concatenated with the visited-by-slot mask
  before the two linear layers (the mask is what decides which actions exist).
- *Feature standardisation*: node features are standardised with the training split's per-feature
  mean and standard deviation (kept as buffers in the checkpoint).
- *Double DQN* (``double_dqn``, option): the online network picks the bootstrap action, the
  target network values it (van Hasselt et al., 2016, https://arxiv.org/abs/1509.06461).
- *n-step returns* (``n_step``, option; 1 is plain DQN): :mod:`learn.rl.nstep`.
- *Dueling head* (``dueling``, option): Q = V + A - mean A (Wang et al., 2016).
- *Classifier posterior in the state* (``class_prob_input``, option): the frozen classifier's class
  probabilities on the captured set join the graph-level inputs (the captured views' angles are
  node inputs in every case); the paper's state is the view graph alone.
- *Aspect estimate in the state* (``aspect_input``, option): the target's orientation in the first
  contact's frame, read from the captured views' features by a linear readout fitted on the
  training table's true aspects, joins the graph-level inputs (:class:`learn.rl.vqf.ViewQNetwork`).

Which options to use is decided on the validation split (the pipeline trains the variants and
keeps the best validation return); the test split is never used for a choice.

Model selection uses the validation split only: the greedy policy is evaluated on every (target,
first-view rotation) episode of val every ``eval_every_steps`` steps and at the end, and the
weights with the highest mean val return (ties: higher accuracy) are kept.

A run writes ``NAME.pt`` (weights), ``NAME.json`` (sidecar: config, classifier sha256, data,
seed, commit, device, steps, wall time, val metrics, stopping, weights sha256),
``NAME.train-log.csv`` and ``NAME.train-curve.png``.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from learn.rl.dqn_log import LogWindow, TrainedPolicy, save_run
from sonarsim.core.errors import ConfigError
from learn.classifiers.features import DeviceFeatures, FeatureSet, all_episodes
from learn.classifiers.frozen import FrozenClassifier
from learn.rl.nstep import NStepAccumulator
from learn.rl.replay import ReplayBuffer, Transitions
from learn.rl.rollouts import EpisodeOutcome, VectorViewSelectionEnv, ViewReward, episode_metrics, run_episodes
from learn.core.runtime import resolve_device, seed_everything
from learn.core.stopping import PlateauStopper
from learn.rl.vqf import (
    QNetworkConfig,
    ViewQNetwork,
    greedy_actions,
    greedy_state_actions,
    masked_q_values,
    state_q_values,
    visited_from_slots,
)

__all__ = [
    "DQNConfig",
    "TrainedPolicy",
    "bootstrap_values",
    "epsilon_at",
    "evaluate_network",
    "linear_schedule",
    "random_valid_actions",
    "train_dqn",
]

# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DQNConfig:
    """One V-QF training run. Step counts are environment steps summed over all environments."""

    total_steps: int = 3_500_000
    """environment-step budget (paper: about 3.5 million); see ``gradient_steps``"""
    gradient_steps: int | None = None
    """budget in gradient steps instead: the run then plans learning_starts +
    ceil(gradient_steps / updates_per_iteration) iterations and ignores total_steps"""
    env_count: int = 256
    """environments stepped in parallel; one iteration = env_count environment steps"""
    buffer_size: int = 1_000_000
    """replay capacity [transitions]"""
    batch_size: int = 1024
    """transitions per gradient step"""
    updates_per_iteration: int = 8
    """gradient steps per iteration (3.5 M steps at 256 envs: about 1.1e5 gradient steps)"""
    learning_rate: float = 5e-4
    """Adam step size"""
    gamma: float = 0.99
    """discount; episodes last at most K steps, so this barely changes the objective"""
    target_sync_steps: int = 40_000
    """environment steps between target-network updates"""
    tau: float = 1.0
    """target update target <- tau * online + (1 - tau) * target (1: hard copy)"""
    start_epsilon: float = 1.0
    """exploration probability at the start"""
    end_epsilon: float = 0.05
    """exploration probability after the linear decay"""
    exploration_steps: int | None = 1_000_000
    """environment steps after learning_starts over which epsilon decays linearly (None: over
    exploration_fraction of the planned steps, the old rule)"""
    exploration_fraction: float = 0.4
    """used only when exploration_steps is None"""
    learning_starts: int = 50_000
    """environment steps of purely random actions before learning starts"""
    max_grad_norm: float = 10.0
    """gradient clipping (global L2 norm; 0 disables)"""
    double_dqn: bool = False
    """Double DQN targets (online network picks, target network values)"""
    n_step: int = 1
    """rewards summed per TD target (1: one-step DQN; :mod:`learn.rl.nstep`)"""
    dueling: bool = False
    """dueling Q head, Q = V + A - mean A (:class:`learn.rl.vqf.ViewQNetwork`)"""
    plateau_patience: int | None = 4
    """stop after this many validation evaluations without a rise of the mean return above
    plateau_min_delta, counted once exploration is over (None: run the whole budget)"""
    plateau_min_delta: float = 0.05
    """smallest rise of the validation mean return that counts as progress"""
    hidden: int = 64
    """width of the GCNConv layer and of the first linear layer"""
    avg_hidden: int = 16
    """hidden width of the Q-network's own angular-view-graph edge MLP"""
    class_prob_input: bool = False
    """give the Q-network the frozen classifier's probabilities on the captured set (not in the paper)"""
    aspect_input: bool = False
    """give the Q-network the target's orientation estimated from the captured views' features by a
    readout fitted on the training table's true aspects (not in the paper; :class:`learn.rl.vqf.ViewQNetwork`)"""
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
    cuda_graph: bool = True
    """on CUDA, replay a group's gradient step as one captured CUDA graph (:mod:`learn.rl.dqn_group`;
    the same arithmetic without the launch cost of its few hundred small kernels)"""

    def __post_init__(self) -> None:
        if isinstance(self.reward, dict):
            object.__setattr__(self, "reward", ViewReward(**self.reward))
        positive = ("total_steps", "env_count", "buffer_size", "batch_size", "updates_per_iteration",
                    "target_sync_steps", "log_every_steps", "eval_every_steps", "hidden", "avg_hidden", "n_step")
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be >= 1 (got {getattr(self, name)})")
        for name in ("gradient_steps", "exploration_steps", "plateau_patience"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be >= 1 or None (got {getattr(self, name)})")
        if self.env_count * self.n_step > self.buffer_size:
            raise ConfigError(f"buffer_size ({self.buffer_size}) must hold n_step iterations "
                              f"(env_count x n_step = {self.env_count * self.n_step})")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ConfigError(f"time_limit_s must be > 0 seconds (got {self.time_limit_s})")
        if not math.isfinite(self.learning_rate) or self.learning_rate <= 0:
            raise ConfigError(f"learning_rate must be a finite number > 0 (got {self.learning_rate})")
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in [0, 1] (got {self.gamma})")
        if not 0.0 < self.tau <= 1.0:
            raise ConfigError(f"tau must be in (0, 1] (got {self.tau})")
        for name in ("start_epsilon", "end_epsilon", "exploration_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1] (got {getattr(self, name)})")
        if self.learning_starts < 0 or self.max_grad_norm < 0 or not self.plateau_min_delta >= 0:
            raise ConfigError("learning_starts, max_grad_norm and plateau_min_delta must be >= 0")

    @property
    def iterations(self) -> int:
        """Planned iterations (each env_count environment steps)."""
        if self.gradient_steps is None:
            return math.ceil(self.total_steps / self.env_count)
        return math.ceil(self.learning_starts / self.env_count) + 1 + math.ceil(
            self.gradient_steps / self.updates_per_iteration)

    @property
    def decay_steps(self) -> float:
        """Environment steps, after learning_starts, over which epsilon decays."""
        if self.exploration_steps is not None:
            return float(self.exploration_steps)
        return self.exploration_fraction * self.iterations * self.env_count


# ---------------------------------------------------------------------------------------------
# Small pure helpers
# ---------------------------------------------------------------------------------------------


def linear_schedule(start: float, end: float, duration: float, t: float) -> float:
    """``start`` at t = 0, linearly to ``end`` at t = duration, then ``end``."""
    if duration <= 0:
        return end
    return start + (end - start) * min(t / duration, 1.0)


def epsilon_at(cfg: DQNConfig, steps_done: int) -> float:
    """Exploration probability after ``steps_done`` environment steps: 1 while only random actions
    fill the buffer, then linear from start_epsilon to end_epsilon over ``cfg.decay_steps``."""
    if steps_done < cfg.learning_starts:
        return 1.0
    return linear_schedule(cfg.start_epsilon, cfg.end_epsilon, cfg.decay_steps, steps_done - cfg.learning_starts)


def random_valid_actions(visited: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One action per row, uniform over the slots not captured (visited [B, K]) and STOP: int64 [B]."""
    weights = torch.cat([(~visited).float(), torch.ones_like(visited[:, :1], dtype=torch.float32)], dim=1)
    return torch.multinomial(weights, 1, generator=generator).squeeze(1)


def bootstrap_values(next_target_q: torch.Tensor, next_online_q: torch.Tensor | None) -> torch.Tensor:
    """The value of the next state in the TD target, from masked Q-values [B, K + 1].

    DQN: ``max_a Q_target(s', a)``. Double DQN (``next_online_q`` given): the online network picks
    ``a* = argmax_a Q_online(s', a)`` and the target network values it, ``Q_target(s', a*)``,
    which removes the max operator's upward bias (van Hasselt et al., 2016).
    """
    if next_online_q is None:
        return next_target_q.max(1).values  # finite: STOP is always valid
    return next_target_q.gather(1, next_online_q.argmax(1, keepdim=True)).squeeze(1)


def evaluate_network(network: ViewQNetwork, data: DeviceFeatures, classifier: FrozenClassifier, targets: np.ndarray,
                     rotations: np.ndarray, *,
                     reward: ViewReward = ViewReward()) -> tuple[dict[str, Any], EpisodeOutcome]:
    """Greedy-policy metrics (:func:`learn.rl.rollouts.episode_metrics`) and outcomes on fixed episodes."""
    was_training = network.training
    network.eval()
    outcome = run_episodes(data, classifier, targets, rotations, greedy_actions(network), device=data.device,
                           reward=reward)
    network.train(was_training)
    return episode_metrics(outcome, network.config.class_count), outcome


def td_errors(online_q: Any, target_q: Any, batch: Transitions, cfg: DQNConfig,
              view_count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-transition Huber loss of Q(s, a) against G + gamma^m (1 - done) V(s_m), V from
    :func:`bootstrap_values`, and Q(s, a) itself (detached): two float32 [M].

    ``online_q(slots, probs)`` and ``target_q(slots, probs)`` give the unmasked Q-values [M, K + 1]
    of the batch's (target, rotation) with these slots (probs None unless the network takes them):
    one network on one run's features (:func:`_td_loss`) or several runs' networks at once
    (:mod:`learn.rl.dqn_group`).
    """
    takes_probs = cfg.class_prob_input
    probs, next_probs = (batch.probs, batch.next_probs) if takes_probs else (None, None)
    q_taken = online_q(batch.slots, probs).gather(1, batch.action[:, None]).squeeze(1)
    with torch.no_grad():
        next_visited = visited_from_slots(batch.next_slots, view_count)
        next_value = bootstrap_values(masked_q_values(target_q(batch.next_slots, next_probs), next_visited),
                                      masked_q_values(online_q(batch.next_slots, next_probs), next_visited)
                                      if cfg.double_dqn else None)
        discount = cfg.gamma ** batch.steps.float()
        # Terminal transitions do not bootstrap; where() also keeps a terminal -inf out of the sum.
        bootstrap = torch.where(batch.done, torch.zeros_like(next_value), discount * next_value)
        td_target = batch.reward + bootstrap
    return F.smooth_l1_loss(q_taken, td_target, reduction="none"), q_taken.detach()


def _td_loss(q_network: ViewQNetwork, target_network: ViewQNetwork, data: DeviceFeatures, batch: Transitions,
             cfg: DQNConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean Huber loss (:func:`td_errors`) of one run's batch and the mean Q(s, a)."""

    def q_of(network: ViewQNetwork):
        return lambda slots, probs: state_q_values(network, data, batch.target, batch.rotation, slots, probs)

    errors, q_taken = td_errors(q_of(q_network), q_of(target_network), batch, cfg, data.view_count)
    return errors.mean(), q_taken.mean()


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


class _Networks(NamedTuple):
    """What one run trains: the online and target Q-networks, their optimizer and the replay."""

    q: ViewQNetwork
    target: ViewQNetwork
    optimizer: torch.optim.Optimizer
    replay: ReplayBuffer


def _networks(cfg: DQNConfig, train_data: FeatureSet, class_count: int, device: torch.device) -> _Networks:
    network_config = QNetworkConfig(train_data.feature_dim, train_data.view_count, class_count, cfg.hidden,
                                    cfg.avg_hidden, cfg.class_prob_input, cfg.dueling, cfg.aspect_input)
    q_network = ViewQNetwork(network_config)
    q_network.set_feature_statistics(train_data.features)
    if cfg.aspect_input:
        q_network.fit_aspect_readout(train_data)
    q_network.to(device)
    target_network = copy.deepcopy(q_network)
    target_network.requires_grad_(False)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=cfg.learning_rate)
    replay = ReplayBuffer(cfg.buffer_size, train_data.view_count, class_count if cfg.class_prob_input else 0, device)
    return _Networks(q_network, target_network, optimizer, replay)


class _Run:
    """The state of one training run: environments, networks, replay, counters and the log.

    :func:`train_dqn` drives it: :meth:`act` (one epsilon-greedy iteration), :meth:`learn`
    (gradient steps), :meth:`sync`, :meth:`log` and :meth:`evaluate`.
    """

    def __init__(self, cfg: DQNConfig, train_data: FeatureSet, val_data: FeatureSet, classifier: Any,
                 device: torch.device) -> None:
        self.cfg, self.device, self.started = cfg, device, time.perf_counter()
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(cfg.seed)
        self.classify = FrozenClassifier(classifier, device)
        self.train_features, self.val_features = DeviceFeatures(train_data, device), DeviceFeatures(val_data, device)
        self.env = VectorViewSelectionEnv(self.train_features, self.classify, env_count=cfg.env_count, device=device,
                                          reward=cfg.reward, all_rotations=cfg.all_rotations, seed=cfg.seed)
        self.env.reset()
        self.nets = _networks(cfg, train_data, int(self.env.probs.shape[1]), device)
        self.nstep = NStepAccumulator(cfg.n_step, cfg.gamma)
        self.val_episodes = all_episodes(val_data, all_rotations=cfg.all_rotations)
        self.log_rows: list[dict[str, Any]] = []
        self.best: dict[str, Any] = {"key": (-math.inf, -math.inf), "state": None, "metrics": None, "step": 0}
        self.stopper = PlateauStopper(cfg.plateau_patience, cfg.plateau_min_delta)
        self.steps_done = self.gradient_steps = 0
        self.epsilon = 1.0
        self.finished = False
        """saved: a group (:mod:`learn.rl.dqn_group`) trains on, this run no longer acts nor counts steps"""
        self.window = LogWindow(device, time.perf_counter())

    @property
    def q_network(self) -> ViewQNetwork:
        return self.nets.q

    @property
    def exploration_over(self) -> bool:
        """Epsilon has reached its end value."""
        return self.steps_done >= self.cfg.learning_starts + self.cfg.decay_steps

    def budget_reached(self) -> bool:
        """The planned environment or gradient steps are done."""
        cfg = self.cfg
        if cfg.gradient_steps is not None:
            return self.gradient_steps >= cfg.gradient_steps
        return self.steps_done >= cfg.iterations * cfg.env_count

    def act(self) -> None:
        """One epsilon-greedy step of every environment, among the slots not captured, into the
        replay (through the n-step accumulator)."""
        cfg, env = self.cfg, self.env
        self.epsilon = epsilon_at(cfg, self.steps_done)
        # The step updates the state in place (and auto-resets finished episodes): copy it first.
        target, rotation, slots, probs = env.target.clone(), env.rotation.clone(), env.slots.clone(), env.probs.clone()
        with torch.no_grad():
            greedy = greedy_state_actions(self.nets.q, self.train_features, target, rotation, slots,
                                          probs if cfg.class_prob_input else None)
        explore = torch.rand(cfg.env_count, device=self.device, generator=self.generator) < self.epsilon
        actions = torch.where(explore, random_valid_actions(env.visited, self.generator), greedy)
        step = env.step(actions)
        ready = self.nstep.push(target, rotation, slots, probs, actions, step)
        self.nets.replay.add(ready.target, ready.rotation, ready.slots, ready.probs, ready.action, ready.reward,
                             ready.next_slots, ready.next_probs, ready.done, ready.steps)
        self.window.add_step(step)
        self.steps_done += cfg.env_count

    def learn(self) -> None:
        """The iteration's gradient steps on uniform replay samples (fewer at the end of a gradient-step budget)."""
        cfg, nets = self.cfg, self.nets
        updates = cfg.updates_per_iteration
        if cfg.gradient_steps is not None:
            updates = min(updates, cfg.gradient_steps - self.gradient_steps)
        for _ in range(updates):
            batch = nets.replay.sample(cfg.batch_size, self.generator)
            loss, q_mean = _td_loss(nets.q, nets.target, self.train_features, batch, cfg)
            nets.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm > 0:
                nn.utils.clip_grad_norm_(nets.q.parameters(), cfg.max_grad_norm)
            nets.optimizer.step()
            self.window.add_update(loss, q_mean)
            self.gradient_steps += 1

    @torch.no_grad()
    def sync(self) -> None:
        """target <- tau * online + (1 - tau) * target."""
        for online, target in zip(self.nets.q.parameters(), self.nets.target.parameters()):
            target.lerp_(online, self.cfg.tau)

    def log(self) -> dict[str, Any]:
        """Append a training row (means over the window since the last row; a non-finite loss stops
        the run, :meth:`learn.rl.dqn_log.LogWindow.row`) and start a new window."""
        row = self.window.row(self.steps_done, self.epsilon, self.started)
        row["gradient_steps"] = self.gradient_steps
        self.log_rows.append(row)
        return row

    def evaluate(self) -> None:
        """Greedy validation: keep the best weights; feed the plateau rule once exploration is over."""
        targets, rotations = self.val_episodes
        metrics, _ = evaluate_network(self.nets.q, self.val_features, self.classify, targets, rotations,
                                      reward=self.cfg.reward)
        self.log_rows.append({"step": self.steps_done, "split": "val", "episodes": metrics["episode_count"],
                              "return": metrics["mean_reward"], "accuracy": metrics["accuracy"],
                              "macro_recall": metrics["macro_recall"], "views": metrics["average_views"],
                              "gradient_steps": self.gradient_steps, "wall_s": time.perf_counter() - self.started})
        key = (metrics["mean_reward"], metrics["accuracy"])
        if key > self.best["key"]:
            self.best.update(key=key, metrics=metrics, step=self.steps_done,
                             state={k: v.detach().cpu().clone() for k, v in self.nets.q.state_dict().items()})
        if self.exploration_over:
            self.stopper.update(metrics["mean_reward"])


def train_dqn(cfg: DQNConfig, train_data: FeatureSet, val_data: FeatureSet, classifier: Any, *,
              out_path: str | Path, provenance: dict[str, Any] | None = None) -> TrainedPolicy:
    """Train V-QF on precomputed features and save the best-on-validation checkpoint.

    Args:
        cfg: the run's configuration.
        train_data: features of the policy's training data (episodes are drawn from it).
        val_data: features of the validation split (model selection and stopping only).
        classifier: the frozen classifier (:class:`learn.classifiers.frozen.FrozenClassifier`, a model, or
            anything :class:`learn.classifiers.frozen.FrozenClassifier` accepts).
        out_path: checkpoint weights file (.pt); sidecar, log and curve go beside it.
        provenance: extra JSON-ready facts for the sidecar (e.g. the classifier's path and hash).

    Returns:
        The checkpoint path, the selected network, its val metrics and the log.
    """
    device = resolve_device(cfg.device)
    seed_everything(cfg.seed)
    check_tables(train_data, val_data)
    run = _Run(cfg, train_data, val_data, classifier, device)
    return train_runs([run], [Path(out_path)], [provenance], learn=run.learn, sync=run.sync)[0]


def check_tables(train_data: FeatureSet, val_data: FeatureSet) -> None:
    """Refuse train and val tables of different K or F."""
    if train_data.view_count != val_data.view_count or train_data.feature_dim != val_data.feature_dim:
        raise ConfigError(f"train features [*, {train_data.view_count}, {train_data.feature_dim}] and val features "
                          f"[*, {val_data.view_count}, {val_data.feature_dim}] differ in K or F")


def train_runs(runs: list[_Run], out_paths: list[Path], provenances: list[dict[str, Any] | None], *,
               learn: Any, sync: Any, release: Any = None) -> list[TrainedPolicy]:
    """The training loop of one run, or of several runs of one configuration that differ only in
    their seeds and data (:mod:`learn.rl.dqn_group`), each saved when it stops.

    Args:
        runs: the runs (their configurations equal but for the seed).
        out_paths, provenances: each run's checkpoint path and extra sidecar facts.
        learn: one iteration's gradient steps of every run not finished (``_Run.learn`` for one run).
        sync: the target-network update of every run.
        release: called with a run just before it is saved (the group gives it weights of its own).

    Returns:
        Each run's :class:`TrainedPolicy`, in the order of ``runs``.
    """
    from tqdm import tqdm

    cfg = runs[0].cfg
    sync_every = max(1, round(cfg.target_sync_steps / cfg.env_count))
    next_log, next_eval, iteration = cfg.log_every_steps, cfg.eval_every_steps, 0
    results: list[TrainedPolicy | None] = [None] * len(runs)
    active = list(range(len(runs)))
    started = runs[0].started
    bar = tqdm(total=cfg.iterations * cfg.env_count, unit="step", unit_scale=True, disable=not cfg.progress,
               desc="train-policy" if len(runs) == 1 else f"train-policy x{len(runs)}")

    def finish(index: int, reason: str) -> None:
        run = runs[index]
        run.finished = True
        if release is not None:
            release(run)
        results[index] = save_run(run, out_paths[index], reason, provenances[index])

    while active:
        # ALGO LOGIC: act, learn from replay, sync the target network
        for index in active:
            runs[index].act()
        lead = runs[active[0]]  # every run has taken the same steps
        if lead.steps_done > cfg.learning_starts:
            learn()
        iteration += 1
        if iteration % sync_every == 0:
            sync()
        # Logging and validation (the only places that wait for the device)
        elapsed_s = time.perf_counter() - started
        out_of_time = cfg.time_limit_s is not None and elapsed_s > cfg.time_limit_s
        if cfg.time_limit_s is not None and lead.gradient_steps == 0 and (
                out_of_time or iteration == _WARM_UP_PROBE_ITERATIONS):
            _check_warm_up_fits(cfg, lead.steps_done, elapsed_s)
        last = lead.budget_reached() or out_of_time
        if lead.steps_done >= next_log or last:
            rows = [runs[index].log() for index in active]
            bar.set_postfix(ret=f"{rows[0]['return']:.2f}", acc=f"{rows[0]['accuracy']:.3f}", eps=f"{lead.epsilon:.2f}")
            next_log = _next_mark(next_log, lead.steps_done, cfg.log_every_steps)
        if lead.steps_done >= next_eval or last:
            for index in active:
                runs[index].evaluate()
            next_eval = _next_mark(next_eval, lead.steps_done, cfg.eval_every_steps)
        bar.update(cfg.env_count)
        for index in [index for index in active if runs[index].stopper.plateaued]:
            run = runs[index]
            tqdm.write(f"{out_paths[index].name}: validation return plateaued after {run.steps_done:,} steps "
                       f"({run.gradient_steps:,} gradient steps)")
            finish(index, "plateau")
            active.remove(index)
        if last and active:
            reason = "time_limit" if out_of_time and not lead.budget_reached() else "budget"
            if reason == "time_limit":
                tqdm.write(f"time limit of {cfg.time_limit_s:g} s reached after {lead.steps_done:,} steps")
            for index in active:
                finish(index, reason)
            break
    bar.close()
    return results


_WARM_UP_PROBE_ITERATIONS = 16
"""Iterations after which a time-limited run checks that its warm-up can end within the limit."""


def _check_warm_up_fits(cfg: DQNConfig, steps_done: int, elapsed_s: float) -> None:
    """Refuse a run whose time limit cannot reach its first gradient step.

    The first ``learning_starts`` environment steps only fill the replay buffer (random actions, no
    learning); a run whose ``time_limit_s`` ends inside them would save an untrained policy. Called
    once early (projecting the warm-up's time from the rate so far) and when the time runs out.

    Raises:
        ConfigError: the warm-up does not fit the time limit; nothing has been written.
    """
    remaining = cfg.learning_starts - steps_done
    if remaining <= 0:
        return
    rate = steps_done / max(elapsed_s, 1e-9)
    projected_s = cfg.learning_starts / rate if rate > 0 else math.inf
    if projected_s <= cfg.time_limit_s:
        return
    raise ConfigError(
        f"time_limit_s = {cfg.time_limit_s:g} s cannot reach the first gradient step: the "
        f"learning_starts = {cfg.learning_starts:,} warm-up steps take about {projected_s:.0f} s here "
        f"({rate:,.0f} environment steps/s); nothing was saved. Raise the time limit or lower learning_starts")


def _next_mark(mark: int, step: int, every: int) -> int:
    """The first multiple-of-``every`` mark after ``step`` (``mark`` the current one)."""
    while mark <= step:
        mark += every
    return mark
