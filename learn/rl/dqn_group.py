"""Several V-QF runs trained at once as one batched group: the pipeline's seeds and classifiers in
one process, at the GPU's speed.

A V-QF gradient step is a few hundred tiny kernels (batch 1024, graphs of at most K = 6 nodes,
64 hidden units), so one run leaves a GPU almost idle, and several runs in separate processes share
it badly (the device switches between their contexts). A group of R runs that share one
:class:`learn.rl.dqn.DQNConfig` but their seeds, classifiers and feature tables (of equal shape) does
each gradient step once for all of them:

- the R Q-networks' parameters are stacked into tensors [R, ...]; each run's own module keeps
  working on a view of its row, so acting, validation and checkpoints are the single-run code;
- one replay sample [R, B] from R ring buffers that share stacked storage;
- the Q-values of all R networks in one call, ``torch.func.vmap`` of the single network's
  :meth:`learn.rl.vqf.ViewQNetwork.forward_padded` (and of :func:`learn.classifiers.features.gather_padded`) over
  the stacked parameters and tables;
- the sum of the R runs' mean TD losses (:func:`learn.rl.dqn.td_errors`), so each run's gradient is its
  own; gradient clipping per run (the L2 norm over that run's parameters, as
  ``clip_grad_norm_``); one Adam over the stacked tensors, which is R independent Adams (it is
  elementwise).

On CUDA (``DQNConfig.cuda_graph``) the step is captured once as a CUDA graph and replayed: after
:data:`GRAPH_WARMUP_STEPS` eager steps, one more step is recorded into a graph that reads the
replay's uniform draws from a fixed tensor (drawn before each replay from the group generator, so
the draws are those of the eager step) and writes the losses into fixed tensors. The graph holds
the same kernels in the same order; what it removes is Python's and the driver's cost of launching
them one by one, which is most of a step's time at these sizes.

What is not shared: each run acts in its own environments with its own classifier and exploration
generator, logs, evaluates on its own validation split, stops on its own plateau (and is saved
then; the group trains on while any run is active) and writes its own checkpoint and sidecar,
which records the group (``group``: its size and index). The replay sample is drawn from one group
generator (seeded with the first run's seed), so a run in a group does not repeat the same run
alone bit for bit; a group is as deterministic as a single run.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn

from learn.rl.dqn import DQNConfig, TrainedPolicy, _Run, check_tables, td_errors, train_runs
from sonarsim.core.errors import ConfigError
from learn.classifiers.features import FeatureSet, gather_padded
from learn.rl.replay import STORAGE_FIELDS, ReplayBuffer, Transitions, stored_transitions
from learn.core.runtime import resolve_device, seed_everything
from learn.rl.vqf import ViewQNetwork, visited_from_slots

__all__ = ["GRAPH_WARMUP_STEPS", "GroupMember", "train_dqn_group"]

GRAPH_WARMUP_STEPS = 3
"""eager gradient steps, on a side stream, before the step is captured: CUDA's lazy set-up (the
cuBLAS workspace, the autograd engine's streams, Adam's state) must happen outside a capture"""


class GroupMember(NamedTuple):
    """One run of a group: what :func:`learn.rl.dqn.train_dqn` takes besides the configuration."""

    train_data: FeatureSet
    val_data: FeatureSet
    classifier: Any
    out_path: Path
    provenance: dict[str, Any] | None = None


class _Padded(nn.Module):
    """A Q-network whose forward is :meth:`ViewQNetwork.forward_padded` (for ``functional_call``)."""

    def __init__(self, network: ViewQNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, *args: Any) -> torch.Tensor:
        return self.network.forward_padded(*args)


def _stack_into(modules: Sequence[nn.Module], requires_grad: bool) -> dict[str, torch.Tensor]:
    """Stack the modules' parameters into [R, ...] tensors and make each module's parameters views
    of its row, so that an in-place update of the stack is an update of every module."""
    named = [dict(module.named_parameters()) for module in modules]
    stacked = {}
    for name in named[0]:
        stack = torch.stack([parameters[name].detach() for parameters in named]).requires_grad_(requires_grad)
        for row, parameters in enumerate(named):
            parameters[name].data = stack.detach()[row]
        stacked[name] = stack
    return stacked


class _GroupReplay:
    """The group's R replay buffers on one stacked storage, sampled [R, B] at once."""

    def __init__(self, buffers: Sequence[ReplayBuffer], device: torch.device) -> None:
        self.buffers = list(buffers)
        self.storage = {}
        for field in STORAGE_FIELDS:
            stack = torch.stack([getattr(buffer, field) for buffer in self.buffers])
            for row, buffer in enumerate(self.buffers):
                setattr(buffer, field, stack[row])
            self.storage[field] = stack
        self.sizes = torch.zeros(len(self.buffers), device=device)
        self.rows = torch.arange(len(self.buffers), device=device)[:, None]

    def refresh(self) -> None:
        """Copy each buffer's size to the device (after the runs have acted)."""
        for row, buffer in enumerate(self.buffers):
            self.sizes[row] = buffer.size

    def sample_at(self, uniform: torch.Tensor) -> Transitions:
        """The transitions at ``uniform`` [R, B] (draws in [0, 1)), row r from buffer r: fields [R, B, ...]."""
        if any(buffer.size == 0 for buffer in self.buffers):
            raise RuntimeError("cannot sample from an empty replay buffer")
        index = torch.minimum((uniform * self.sizes[:, None]).long(), self.sizes[:, None].long() - 1)
        return stored_transitions({field: tensor[self.rows, index] for field, tensor in self.storage.items()})


class _GroupLearner:
    """The stacked networks, optimizer and replay of a group, and its gradient step."""

    def __init__(self, runs: Sequence[_Run], cfg: DQNConfig, device: torch.device) -> None:
        self.runs, self.cfg = list(runs), cfg
        self.template = _Padded(copy.deepcopy(runs[0].nets.q))
        self.online = _stack_into([run.nets.q for run in runs], requires_grad=True)
        self.target = _stack_into([run.nets.target for run in runs], requires_grad=False)
        # The feature statistics (buffers) of each run's network; its target network has the same.
        self.buffers = {f"network.{name}": torch.stack([dict(run.nets.q.named_buffers())[name] for run in runs])
                        for name, _ in runs[0].nets.q.named_buffers()}
        # capturable: Adam keeps its step counts on the device, so that its step can be captured.
        self.optimizer = torch.optim.Adam(list(self.online.values()), lr=cfg.learning_rate,
                                          capturable=device.type == "cuda")
        self.replay = _GroupReplay([run.nets.replay for run in runs], device)
        self.features = torch.stack([run.train_features.features for run in runs])
        self.slot_angles = torch.stack([run.train_features.slot_angles_rad for run in runs])
        self.physical_view = runs[0].train_features.physical_view
        self.view_count = runs[0].train_features.view_count
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(cfg.seed)
        in_dims = (0, 0, 0, 0, 0, 0, 0, 0, 0 if cfg.class_prob_input else None)
        self._member_q = torch.func.vmap(self._one_member_q, in_dims=in_dims)
        # The replay's draws of one step (the graph's input) and the CUDA graph, once captured.
        self.uniform = torch.zeros(len(runs), cfg.batch_size, device=device)
        self.graphed = cfg.cuda_graph and device.type == "cuda"
        self.graph: torch.cuda.CUDAGraph | None = None
        self.graph_outputs: tuple[torch.Tensor, torch.Tensor] | None = None
        self.eager_steps = 0

    def _one_member_q(self, parameters: dict[str, torch.Tensor], buffers: dict[str, torch.Tensor],
                      features: torch.Tensor, slot_angles: torch.Tensor, target: torch.Tensor, rotation: torch.Tensor,
                      slots: torch.Tensor, visited: torch.Tensor, probs: torch.Tensor | None) -> torch.Tensor:
        gathered, angles, captured = gather_padded(features, slot_angles, self.physical_view, target, rotation, slots)
        return torch.func.functional_call(self.template, {**parameters, **buffers},
                                          (gathered, angles, captured, visited, probs))

    def q_values(self, parameters: dict[str, torch.Tensor], batch: Transitions):
        """``q(slots, probs)`` for :func:`learn.rl.dqn.td_errors`: every run's Q-values on its rows of
        the flattened batch [R * B], run-major."""
        count = len(self.runs)
        target, rotation = batch.target.view(count, -1), batch.rotation.view(count, -1)
        prefixed = {f"network.{name}": tensor for name, tensor in parameters.items()}

        def q(slots: torch.Tensor, probs: torch.Tensor | None) -> torch.Tensor:
            visited = visited_from_slots(slots, self.view_count)  # row-wise, outside the vmap (it scatters)
            shaped = (slots.view(count, -1, self.view_count), visited.view(count, -1, self.view_count),
                      None if probs is None else probs.view(count, -1, probs.shape[-1]))
            values = self._member_q(prefixed, self.buffers, self.features, self.slot_angles, target, rotation, *shaped)
            return values.flatten(0, 1)

        return q

    def learn(self) -> None:
        """One iteration's gradient steps for every run (the finished ones too: their checkpoints
        are written; only the active runs count the steps)."""
        cfg = self.cfg
        self.replay.refresh()
        updates = cfg.updates_per_iteration
        if cfg.gradient_steps is not None:
            lead = next(run for run in self.runs if not run.finished)
            updates = min(updates, cfg.gradient_steps - lead.gradient_steps)
        for _ in range(updates):
            torch.rand(self.uniform.shape, generator=self.generator, device=self.uniform.device, out=self.uniform)
            self._count(*self._sampled_step())

    def step(self, batch: Transitions) -> None:
        """One gradient step of every run on its rows of ``batch`` (fields [R * B, ...], run-major)."""
        self._count(*self._update(batch))

    def _sampled_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One gradient step on the replay's transitions at :attr:`uniform`: eager, or the graph's replay
        (captured here after the warm-up steps)."""
        if not self.graphed:
            return self._update(self._batch())
        if self.graph is None and self.eager_steps >= GRAPH_WARMUP_STEPS:
            self._capture()
        if self.graph is not None:
            self.graph.replay()
            return self.graph_outputs
        # Warm-up: eager steps on a side stream (what a capture must not be the first to do).
        stream, main = torch.cuda.Stream(self.uniform.device), torch.cuda.current_stream(self.uniform.device)
        stream.wait_stream(main)
        with torch.cuda.stream(stream):
            outputs = self._update(self._batch())
        main.wait_stream(stream)
        self.eager_steps += 1
        return outputs

    def _capture(self) -> None:
        """Record one step into :attr:`graph` (a capture runs nothing: the caller replays it)."""
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            self.graph_outputs = self._update(self._batch())
        self.graph = graph

    def _batch(self) -> Transitions:
        sample = self.replay.sample_at(self.uniform)
        return Transitions(*(field.flatten(0, 1) for field in sample))

    def _update(self, batch: Transitions) -> tuple[torch.Tensor, torch.Tensor]:
        """The gradient step itself, tensors only (so it can be captured): each run's mean TD loss
        and mean Q(s, a), [R] each."""
        cfg, count = self.cfg, len(self.runs)
        errors, q_taken = td_errors(self.q_values(self.online, batch), self.q_values(self.target, batch), batch,
                                    cfg, self.view_count)
        losses = errors.view(count, -1).mean(1)
        # None, not zeros: the backward then writes the gradients (in a capture, into the graph's memory).
        self.optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()
        if cfg.max_grad_norm > 0:
            self._clip_per_run(cfg.max_grad_norm)
        self.optimizer.step()
        return losses.detach(), q_taken.view(count, -1).mean(1)

    def _count(self, losses: torch.Tensor, q_means: torch.Tensor) -> None:
        """Add a step's losses to the active runs' log windows (before the next step overwrites a
        graph's outputs) and count it."""
        for row, run in enumerate(self.runs):
            if not run.finished:
                run.window.add_update(losses[row], q_means[row])
                run.gradient_steps += 1

    def _clip_per_run(self, max_norm: float) -> None:
        """``clip_grad_norm_`` of each run's parameters (row r of every stacked gradient)."""
        grads = [tensor.grad for tensor in self.online.values() if tensor.grad is not None]
        norms = torch.stack([grad.flatten(1).pow(2).sum(1) for grad in grads]).sum(0).sqrt()
        scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
        for grad in grads:
            grad.mul_(scale.view(-1, *([1] * (grad.dim() - 1))))

    @torch.no_grad()
    def sync(self) -> None:
        """target <- tau * online + (1 - tau) * target, every run at once."""
        for name, target in self.target.items():
            target.lerp_(self.online[name], self.cfg.tau)

    @staticmethod
    def release(run: _Run) -> None:
        """Give a finished run's modules weights of their own (the stack trains on)."""
        for module in (run.nets.q, run.nets.target):
            for parameter in module.parameters():
                parameter.data = parameter.data.clone()


def train_dqn_group(cfgs: Sequence[DQNConfig], members: Sequence[GroupMember]) -> list[TrainedPolicy]:
    """Train R V-QF runs at once, each as :func:`learn.rl.dqn.train_dqn` would (see the module).

    Args:
        cfgs: one configuration per run, equal but for ``seed``.
        members: each run's tables, classifier, checkpoint path and provenance; the train tables of
            equal shape (the same split of one store), the val tables of equal K and F.

    Returns:
        Each run's :class:`learn.rl.dqn.TrainedPolicy`, in order.
    """
    if len(cfgs) != len(members) or not members:
        raise ConfigError(f"a group needs one configuration per member ({len(cfgs)} for {len(members)})")
    first = dataclasses.replace(cfgs[0], seed=0)
    if any(dataclasses.replace(cfg, seed=0) != first for cfg in cfgs):
        raise ConfigError("the runs of a group must share every setting but the seed")
    shape = members[0].train_data.features.shape
    for member in members:
        check_tables(member.train_data, member.val_data)
        if member.train_data.features.shape != shape or member.val_data.feature_dim != shape[2]:
            raise ConfigError(f"the runs of a group need train tables of one shape {tuple(shape)} "
                              f"(got {tuple(member.train_data.features.shape)} for {member.out_path})")
    paths = [Path(member.out_path) for member in members]
    if len(set(paths)) != len(paths):
        raise ConfigError("two runs of the group write the same out_path", fields=('out_path',))
    device = resolve_device(cfgs[0].device)
    runs = []
    for index, (cfg, member) in enumerate(zip(cfgs, members)):
        seed_everything(cfg.seed)
        runs.append(_Run(cfg, member.train_data, member.val_data, member.classifier, device))
    learner = _GroupLearner(runs, cfgs[0], device)
    provenances = [{**(member.provenance or {}), "group": {"size": len(members), "index": index,
                                                           "seeds": [cfg.seed for cfg in cfgs]}}
                   for index, member in enumerate(members)]
    return train_runs(runs, paths, provenances, learn=learner.learn, sync=learner.sync, release=learner.release)
