"""V-QF, the View-Q Function: a DQN that learns which side to scan (paper, Sec. III-C).

The file reads top to bottom: the configuration (:class:`DQNConfig`), two small helpers (schedule,
random valid actions), then the training loop (:func:`train_dqn`). The Q-network and greedy action
selection are :mod:`learn.vqf`, the checkpoints :func:`learn.checkpoint.save_policy_checkpoint` and
:func:`learn.checkpoint.load_policy_checkpoint`, the learning-curve plot
:func:`learn.plots.plot_learning_curves`.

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
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sonarsim.atomic import atomic_write_text

from .errors import ConfigError
from .features import DeviceFeatures, FeatureSet, all_episodes
from .frozen import FrozenClassifier
from .replay import ReplayBuffer, Transitions
from .rollouts import EpisodeOutcome, VectorViewSelectionEnv, ViewReward, episode_metrics, run_episodes
from .runtime import resolve_device, seed_everything
from .vqf import (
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


# ---------------------------------------------------------------------------------------------
# Small pure helpers
# ---------------------------------------------------------------------------------------------


def linear_schedule(start: float, end: float, duration: float, t: float) -> float:
    """``start`` at t = 0, linearly to ``end`` at t = duration, then ``end``."""
    if duration <= 0:
        return end
    return start + (end - start) * min(t / duration, 1.0)


def random_valid_actions(visited: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One action per row, uniform over the slots not captured (visited [B, K]) and STOP: int64 [B]."""
    weights = torch.cat([(~visited).float(), torch.ones_like(visited[:, :1], dtype=torch.float32)], dim=1)
    return torch.multinomial(weights, 1, generator=generator).squeeze(1)


def evaluate_network(network: ViewQNetwork, data: DeviceFeatures, classifier: FrozenClassifier, targets: np.ndarray,
                     rotations: np.ndarray, *,
                     reward: ViewReward = ViewReward()) -> tuple[dict[str, Any], EpisodeOutcome]:
    """Greedy-policy metrics (:func:`learn.rollouts.episode_metrics`) and outcomes on fixed episodes."""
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


class _Window:
    """Sums over the episodes finished and the updates made since the last log row; they stay on the
    device so that the loop does not wait on the GPU between log rows."""

    _SUMS = ("episodes", "return", "correct", "views", "loss", "q")

    def __init__(self, device: torch.device, started: float) -> None:
        zero = torch.zeros((), device=device)
        self.sums = {key: zero.clone() for key in self._SUMS}
        self.updates = 0
        self.started = started
        self.step = 0

    def add_step(self, step: Any) -> None:
        """Count the episodes that ``step`` (a :class:`learn.rollouts.VectorStep`) finished."""
        done = step.done.float()
        self.sums["episodes"] += done.sum()
        self.sums["return"] += (step.episode_return * done).sum()
        self.sums["correct"] += (step.correct.float() * done).sum()
        self.sums["views"] += (step.next_count.float() * done).sum()

    def add_update(self, loss: torch.Tensor, q_mean: torch.Tensor) -> None:
        self.sums["loss"] += loss.detach()
        self.sums["q"] += q_mean
        self.updates += 1

    def row(self, steps_done: int, epsilon: float, run_started: float) -> dict[str, Any]:
        """The training-log row of this window; then the window starts again.

        Raises:
            CheckpointError: the summed loss is not finite (training diverged; nothing is saved).
        """
        from .checkpoint import finite_loss

        now = time.perf_counter()
        sums = self.sums
        episodes = max(sums["episodes"].item(), 1.0)
        updates = max(self.updates, 1)
        row = {"step": steps_done, "split": "train", "episodes": int(sums["episodes"].item()),
               "return": sums["return"].item() / episodes, "accuracy": sums["correct"].item() / episodes,
               "views": sums["views"].item() / episodes, "epsilon": epsilon,
               "loss": finite_loss(sums["loss"].item(), f"step {steps_done}") / updates if self.updates else float("nan"),
               "q_mean": sums["q"].item() / updates if self.updates else float("nan"),
               "steps_per_s": (steps_done - self.step) / max(now - self.started, 1e-9),
               "wall_s": now - run_started}
        for value in sums.values():
            value.zero_()
        self.updates, self.started, self.step = 0, now, steps_done
        return row


class _Networks(NamedTuple):
    """What one run trains: the online and target Q-networks, their optimizer and the replay."""

    q: ViewQNetwork
    target: ViewQNetwork
    optimizer: torch.optim.Optimizer
    replay: ReplayBuffer


def _networks(cfg: DQNConfig, train_data: FeatureSet, class_count: int, device: torch.device) -> _Networks:
    network_config = QNetworkConfig(train_data.feature_dim, train_data.view_count, class_count, cfg.hidden,
                                    cfg.avg_hidden, cfg.class_prob_input)
    q_network = ViewQNetwork(network_config)
    q_network.set_feature_statistics(train_data.features)
    q_network.to(device)
    target_network = copy.deepcopy(q_network)
    target_network.requires_grad_(False)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=cfg.learning_rate)
    replay = ReplayBuffer(cfg.buffer_size, train_data.view_count, class_count if cfg.class_prob_input else 0, device)
    return _Networks(q_network, target_network, optimizer, replay)


def _act(env: VectorViewSelectionEnv, nets: _Networks, features: DeviceFeatures, epsilon: float, cfg: DQNConfig,
         generator: torch.Generator) -> Any:
    """ALGO LOGIC: one epsilon-greedy step of every environment, among the slots not captured, into
    the replay; returns the :class:`learn.rollouts.VectorStep`."""
    # The step updates the state in place (and auto-resets finished episodes): copy it first.
    target, rotation, slots, probs = env.target.clone(), env.rotation.clone(), env.slots.clone(), env.probs.clone()
    with torch.no_grad():
        greedy = greedy_state_actions(nets.q, features, target, rotation, slots, probs if cfg.class_prob_input else None)
    explore = torch.rand(cfg.env_count, device=features.device, generator=generator) < epsilon
    actions = torch.where(explore, random_valid_actions(env.visited, generator), greedy)
    step = env.step(actions)
    nets.replay.add(target, rotation, slots, probs, actions, step.reward, step.next_slots, step.next_probs, step.done)
    return step


def _learn(nets: _Networks, features: DeviceFeatures, cfg: DQNConfig, generator: torch.Generator,
           window: _Window) -> int:
    """ALGO LOGIC: ``updates_per_iteration`` gradient steps on replayed transitions; returns their count."""
    for _ in range(cfg.updates_per_iteration):
        batch = nets.replay.sample(cfg.batch_size, generator)
        loss, q_mean = _td_loss(nets.q, nets.target, features, batch, cfg)
        nets.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(nets.q.parameters(), cfg.max_grad_norm)
        nets.optimizer.step()
        window.add_update(loss, q_mean)
    return cfg.updates_per_iteration


@torch.no_grad()
def _sync_target(nets: _Networks, tau: float) -> None:
    for online, target in zip(nets.q.parameters(), nets.target.parameters()):
        target.lerp_(online, tau)


def train_dqn(cfg: DQNConfig, train_data: FeatureSet, val_data: FeatureSet, classifier: Any, *,
              out_path: str | Path, provenance: dict[str, Any] | None = None) -> TrainedPolicy:
    """Train V-QF on precomputed features and save the best-on-validation checkpoint.

    Args:
        cfg: the run's configuration.
        train_data: features of the training split (episodes are drawn from it).
        val_data: features of the validation split (model selection only).
        classifier: the frozen classifier (:class:`learn.frozen.FrozenClassifier`, a model, or
            anything :class:`learn.frozen.FrozenClassifier` accepts).
        out_path: checkpoint weights file (.pt); sidecar, log and curve go beside it.
        provenance: extra JSON-ready facts for the sidecar (e.g. the classifier's path and hash).

    Returns:
        The checkpoint path, the selected network, its val metrics and the log.
    """
    from tqdm import tqdm

    started = time.perf_counter()
    device = resolve_device(cfg.device)
    seed_everything(cfg.seed)
    generator = torch.Generator(device=device)
    generator.manual_seed(cfg.seed)
    if train_data.view_count != val_data.view_count or train_data.feature_dim != val_data.feature_dim:
        raise ConfigError(f"train features [*, {train_data.view_count}, {train_data.feature_dim}] and val features "
                          f"[*, {val_data.view_count}, {val_data.feature_dim}] differ in K or F")
    classify = FrozenClassifier(classifier, device)
    train_features, val_features = DeviceFeatures(train_data, device), DeviceFeatures(val_data, device)
    env = VectorViewSelectionEnv(train_features, classify, env_count=cfg.env_count, device=device, reward=cfg.reward,
                                 all_rotations=cfg.all_rotations, seed=cfg.seed)
    env.reset()
    nets = _networks(cfg, train_data, int(env.probs.shape[1]), device)
    selection = _Selection(nets.q, val_features, classify, *all_episodes(val_data, all_rotations=cfg.all_rotations),
                           cfg.reward, started)

    iterations = math.ceil(cfg.total_steps / cfg.env_count)
    sync_every = max(1, round(cfg.target_sync_steps / cfg.env_count))
    decay_steps = cfg.exploration_fraction * cfg.total_steps
    window = _Window(device, time.perf_counter())
    next_log, next_eval = cfg.log_every_steps, cfg.eval_every_steps
    bar = tqdm(total=iterations * cfg.env_count, unit="step", unit_scale=True, disable=not cfg.progress,
               desc="train-policy")
    steps_done = gradient_steps = 0
    for iteration in range(iterations):
        epsilon = linear_schedule(cfg.start_epsilon, cfg.end_epsilon, decay_steps, steps_done)
        if steps_done < cfg.learning_starts:
            epsilon = 1.0
        window.add_step(_act(env, nets, train_features, epsilon, cfg, generator))
        steps_done += cfg.env_count
        if steps_done > cfg.learning_starts:
            gradient_steps += _learn(nets, train_features, cfg, generator, window)
        if (iteration + 1) % sync_every == 0:
            _sync_target(nets, cfg.tau)

        # Logging and validation (the only places that wait for the device)
        out_of_time = cfg.time_limit_s is not None and time.perf_counter() - started > cfg.time_limit_s
        last = iteration == iterations - 1 or out_of_time
        if steps_done >= next_log or last:
            row = window.row(steps_done, epsilon, started)
            selection.log_rows.append(row)
            bar.set_postfix(ret=f"{row['return']:.2f}", acc=f"{row['accuracy']:.3f}", views=f"{row['views']:.2f}",
                            eps=f"{epsilon:.2f}")
            while next_log <= steps_done:
                next_log += cfg.log_every_steps
        if steps_done >= next_eval or last:
            selection.evaluate(steps_done)
            while next_eval <= steps_done:
                next_eval += cfg.eval_every_steps
        bar.update(cfg.env_count)
        if out_of_time:
            tqdm.write(f"time limit of {cfg.time_limit_s:g} s reached after {steps_done:,} of "
                       f"{iterations * cfg.env_count:,} steps")
            break
    bar.close()
    nets.q.load_state_dict(selection.best_state)
    nets.q.eval()
    counts = {"environment_steps": steps_done, "gradient_steps": gradient_steps}
    return _save_run(cfg, nets.q, selection, train_data, val_data, device, counts, started, Path(out_path),
                     provenance)


class _Selection:
    """Model selection on the validation split: the greedy policy's metrics at each evaluation, and
    the weights with the highest mean val return (ties: higher accuracy). Holds the training log."""

    def __init__(self, network: ViewQNetwork, features: DeviceFeatures, classify: FrozenClassifier,
                 targets: np.ndarray, rotations: np.ndarray, reward: ViewReward, started: float) -> None:
        self.network, self.features, self.classify = network, features, classify
        self.targets, self.rotations, self.reward, self.started = targets, rotations, reward, started
        self.log_rows: list[dict[str, Any]] = []
        self.best_key = (-math.inf, -math.inf)
        self.best_state: dict[str, torch.Tensor] | None = None
        self.best_metrics: dict[str, Any] | None = None
        self.best_step = 0

    def evaluate(self, step: int) -> None:
        metrics, _ = evaluate_network(self.network, self.features, self.classify, self.targets, self.rotations,
                                      reward=self.reward)
        self.log_rows.append({"step": step, "split": "val", "episodes": metrics["episode_count"],
                              "return": metrics["mean_reward"], "accuracy": metrics["accuracy"],
                              "macro_recall": metrics["macro_recall"], "views": metrics["average_views"],
                              "wall_s": time.perf_counter() - self.started})
        key = (metrics["mean_reward"], metrics["accuracy"])
        if key > self.best_key:
            self.best_key, self.best_metrics, self.best_step = key, metrics, step
            self.best_state = {k: v.detach().cpu().clone() for k, v in self.network.state_dict().items()}


def _save_run(cfg: DQNConfig, network: ViewQNetwork, selection: _Selection, train_data: FeatureSet,
              val_data: FeatureSet, device: torch.device, counts: dict[str, int], started: float, out_path: Path,
              provenance: dict[str, Any] | None) -> TrainedPolicy:
    """Checkpoint and sidecar, training log and curve of a finished run."""
    from .checkpoint import device_description, git_commit, save_policy_checkpoint
    from .plots import plot_learning_curves

    wall_s = time.perf_counter() - started
    sidecar = {
        "policy": "v-qf",
        "dqn_config": _plain(dataclasses.asdict(cfg)),
        "network_config": dataclasses.asdict(network.config),
        "data": {"train": _data_info(train_data), "val": _data_info(val_data)},
        "seed": cfg.seed,
        "commit": git_commit(),
        "device": device_description(device),
        "torch": torch.__version__,
        **counts,
        "wall_time_s": round(wall_s, 2),
        "selected_step": selection.best_step,
        "val_metrics": selection.best_metrics,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        **(provenance or {}),
    }
    save_policy_checkpoint(network, out_path, provenance=sidecar)
    log_rows = selection.log_rows
    _write_log(log_rows, out_path.with_suffix(".train-log.csv"))
    title = f"V-QF {out_path.stem}: {counts['environment_steps']:,} steps, {wall_s:.0f} s, {device_description(device)}"
    try:
        plot_learning_curves(log_rows, out_path.with_suffix(".train-curve.png"), title=title)
    except ImportError:  # a GPU machine without matplotlib: `python -m learn replot` draws it later from the CSV
        print(f"matplotlib is not installed: skipped {out_path.with_suffix('.train-curve.png')}")
    return TrainedPolicy(out_path, network, selection.best_metrics, log_rows)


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


