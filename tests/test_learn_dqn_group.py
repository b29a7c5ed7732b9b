"""Tests of the batched V-QF group (``learn.rl.dqn_group``): its gradient step is each run's own step,
and a group trains, stops and saves each run as a single run would (CPU, tiny problems)."""

from __future__ import annotations

import copy
import dataclasses
import json

import pytest
import torch
from torch import nn

from learn.rl.dqn import DQNConfig, _Run, _td_loss
from learn.rl.dqn_group import GroupMember, _GroupLearner, train_dqn_group
from sonarsim.core.errors import ConfigError
from learn.rl.replay import Transitions
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_dqn import SHORT_RUN
from test_learn_env import SumStub, aspect_table, informative_table, random_table, tiny_classifier


def _runs(cfg: DQNConfig, seeds: list[int], tables: list, device: str = "cpu") -> list[_Run]:
    runs = []
    for seed, table in zip(seeds, tables):
        torch.manual_seed(seed)
        runs.append(_Run(dataclasses.replace(cfg, seed=seed), table, random_table(6, seed=seed + 50),
                         tiny_classifier(seed=seed), torch.device(device)))
    return runs


@pytest.mark.parametrize("options", [{}, {"double_dqn": True, "class_prob_input": True, "n_step": 3},
                                     {"aspect_input": True}], ids=["dqn", "double-posterior", "aspect"])
def test_group_step_is_each_runs_own_step(options):
    """One group gradient step on a run-major batch moves every run's weights exactly as that run's
    own step (its mean TD loss, its gradient clipping, its Adam) on its rows of the batch."""
    cfg = DQNConfig(env_count=8, buffer_size=256, batch_size=16, learning_starts=0, hidden=16, avg_hidden=8,
                    max_grad_norm=0.05, progress=False, **options)  # a small norm: the clipping acts
    tables = aspect_table if cfg.aspect_input else random_table
    runs = _runs(cfg, [0, 1, 2], [tables(10, seed=s) for s in (0, 1, 2)])
    for _ in range(4):  # fill the replays
        for run in runs:
            run.act()
    solo = [(copy.deepcopy(run.nets.q), copy.deepcopy(run.nets.target)) for run in runs]
    batches = [run.nets.replay.sample(cfg.batch_size, torch.Generator().manual_seed(7 + i)) for i, run in enumerate(runs)]
    expected = []
    for (q, target), run, batch in zip(solo, runs, batches):
        optimizer = torch.optim.Adam(q.parameters(), lr=cfg.learning_rate)
        loss, _ = _td_loss(q, target, run.train_features, batch, cfg)
        optimizer.zero_grad()
        loss.backward()
        norm = nn.utils.clip_grad_norm_(q.parameters(), cfg.max_grad_norm)
        assert float(norm) > cfg.max_grad_norm
        optimizer.step()
        expected.append({name: p.detach().clone() for name, p in q.named_parameters()})
    learner = _GroupLearner(runs, cfg, torch.device("cpu"))
    learner.step(Transitions(*(torch.cat(fields) for fields in zip(*batches))))
    for run, want in zip(runs, expected):
        got = dict(run.nets.q.named_parameters())
        for name, value in want.items():
            torch.testing.assert_close(got[name].detach(), value, rtol=1e-5, atol=1e-6, msg=name)
        assert run.gradient_steps == 1


def test_group_sync_and_replay_share_the_stack():
    """The runs' modules and replay buffers are views of the group's stacked tensors: a target sync
    of the stack is every run's sync, and what a run adds to its buffer is sampled from its row."""
    cfg = DQNConfig(env_count=8, buffer_size=64, batch_size=32, learning_starts=0, hidden=16, avg_hidden=8, tau=0.5,
                    progress=False)
    runs = _runs(cfg, [0, 1], [random_table(10, seed=0), random_table(10, seed=1)])
    learner = _GroupLearner(runs, cfg, torch.device("cpu"))
    with torch.no_grad():
        for tensor in learner.online.values():
            tensor.add_(1.0)
    before = [{n: p.detach().clone() for n, p in run.nets.target.named_parameters()} for run in runs]
    learner.sync()
    for run, old in zip(runs, before):
        online = dict(run.nets.q.named_parameters())
        for name, value in run.nets.target.named_parameters():
            torch.testing.assert_close(value.detach(), 0.5 * (old[name] + online[name].detach()))
    runs[0].act()
    runs[1].act()
    runs[1].act()
    learner.replay.refresh()
    sample = learner.replay.sample_at(torch.rand(2, 32, generator=torch.Generator().manual_seed(0)))
    assert sample.target.shape == (2, 32)
    for row, run in enumerate(runs):
        stored = set(run.nets.replay._target[:run.nets.replay.size].tolist())
        assert set(sample.target[row].tolist()) <= stored
    assert runs[0].nets.replay.size == 8 and runs[1].nets.replay.size == 16


def test_group_trains_saves_and_records_each_run(tmp_path):
    """A group of two runs learns the informative-view problem in both, writes two checkpoints whose
    sidecars record their own seed, the group and their steps, and is deterministic."""
    cfg = SHORT_RUN
    members = [GroupMember(informative_table(64, seed=s), informative_table(48, seed=10 + s), SumStub(),
                           tmp_path / f"vqf{s}.pt", {"classifier": {"path": "stub"}}) for s in (0, 1)]
    results = train_dqn_group([dataclasses.replace(cfg, seed=s) for s in (0, 1)], members)
    for index, result in enumerate(results):
        sidecar = json.loads(result.path.with_suffix(".json").read_text())
        assert sidecar["seed"] == index and sidecar["group"] == {"size": 2, "index": index, "seeds": [0, 1]}
        assert sidecar["gradient_steps"] > 0 and sidecar["environment_steps"] >= cfg.total_steps
        assert result.val_metrics["accuracy"] >= 0.9 and result.val_metrics["mean_reward"] > 7.0
    again = train_dqn_group([dataclasses.replace(cfg, seed=s) for s in (0, 1)],
                            [m._replace(out_path=tmp_path / f"again{i}.pt") for i, m in enumerate(members)])
    for first, second in zip(results, again):
        for (name, a), b in zip(first.network.state_dict().items(), second.network.state_dict().values()):
            torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)


def test_group_refuses_runs_that_differ_in_more_than_the_seed(tmp_path):
    table = random_table(10)
    member = GroupMember(table, table, tiny_classifier(), tmp_path / "a.pt")
    cfg = DQNConfig(progress=False)
    with pytest.raises(ConfigError, match="every setting but the seed"):
        train_dqn_group([cfg, dataclasses.replace(cfg, double_dqn=True)], [member, member._replace(out_path=tmp_path / "b.pt")])
    with pytest.raises(ConfigError, match="one shape"):
        train_dqn_group([cfg, cfg], [member, member._replace(train_data=random_table(12), out_path=tmp_path / "b.pt")])
    with pytest.raises(ConfigError, match="same out_path"):
        train_dqn_group([cfg, cfg], [member, member])


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_group_cuda_graph_replays_the_eager_steps():
    """On CUDA the group's step, captured once and replayed, moves every run's weights as the same
    steps launched kernel by kernel: 3 warm-up steps, the capture, then replays, with the runs acting
    (and so writing the replay the graph reads) between iterations."""
    cfg = DQNConfig(env_count=8, buffer_size=256, batch_size=16, learning_starts=0, hidden=16, avg_hidden=8,
                    updates_per_iteration=4, max_grad_norm=0.05, double_dqn=True, class_prob_input=True, n_step=3,
                    progress=False, device="cuda")
    weights, q_means = [], []
    for graphed in (False, True):
        runs = _runs(dataclasses.replace(cfg, cuda_graph=graphed), [0, 1, 2],
                     [random_table(10, seed=s) for s in (0, 1, 2)], device="cuda")
        for _ in range(4):
            for run in runs:
                run.act()
        learner = _GroupLearner(runs, dataclasses.replace(cfg, cuda_graph=graphed), torch.device("cuda"))
        for _ in range(3):  # 12 steps: warm-up, capture and 8 replays when graphed
            learner.learn()
            for run in runs:
                run.act()
        assert (learner.graph is not None) == graphed
        assert all(run.gradient_steps == 12 for run in runs)
        weights.append([{n: p.detach().cpu().clone() for n, p in run.nets.q.named_parameters()} for run in runs])
        q_means.append([float(run.window.sums["q"]) for run in runs])
    for eager, graphed in zip(*weights):
        for name, value in eager.items():
            torch.testing.assert_close(graphed[name], value, rtol=1e-4, atol=1e-5, msg=name)
    # the log windows saw every replay's outputs (not 12 copies of the last)
    assert q_means[1] == pytest.approx(q_means[0], rel=1e-4, abs=1e-5)
