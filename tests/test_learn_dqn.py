"""Tests of the V-QF DQN (``learn.rl.dqn``) and its replay buffer (CPU, tiny problems; one CUDA test)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from learn.rl.policy_checkpoint import load_policy_checkpoint, save_policy_checkpoint
from learn.rl.dqn import DQNConfig, linear_schedule, random_valid_actions, train_dqn
from learn.classifiers.features import DeviceFeatures, all_episodes
from learn.rl.rollouts import VectorViewSelectionEnv, run_episodes
from learn.rl.vqf import QNetworkConfig, ViewQNetwork, greedy_actions, masked_q_values, state_q_values, visited_from_slots
from learn.core.errors import CheckpointError
from sonarsim.core.errors import ConfigError
from learn.rl.replay import ReplayBuffer
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_env import K, STOP, SumStub, aspect_table, informative_table, random_table, tiny_classifier

#: A few thousand steps, sized so that a 2-core CPU learns the informative-view problem in seconds.
SHORT_RUN = DQNConfig(total_steps=8000, env_count=32, buffer_size=20000, batch_size=128, updates_per_iteration=1,
                      learning_rate=1e-3, target_sync_steps=500, learning_starts=500, exploration_steps=3500,
                      log_every_steps=1000, eval_every_steps=1000, all_rotations=False, hidden=32, progress=False,
                      plateau_patience=None)


def random_network(feature_dim: int = 8, *, class_count: int = 5, seed: int = 0, **kwargs) -> ViewQNetwork:
    torch.manual_seed(seed)
    return ViewQNetwork(QNetworkConfig(feature_dim, K, class_count, **kwargs)).eval()


@pytest.fixture(scope="module")
def informative_run(tmp_path_factory):
    """A short DQN run on the problem where only slot 3 is informative (first contact fixed)."""
    out = tmp_path_factory.mktemp("dqn") / "vqf.pt"
    result = train_dqn(SHORT_RUN, informative_table(64, seed=0), informative_table(48, seed=1), SumStub(),
                       out_path=out, provenance={"classifier": {"path": "stub", "weights_sha256": "0" * 64}})
    return result, out


def test_short_run_learns_to_take_the_informative_view(informative_run):
    """After a few thousand steps the greedy policy takes slot 3 and stops (> 80% of episodes),
    and is nearly always right, far above the 50% of stopping at once."""
    result, _ = informative_run
    val = informative_table(48, seed=1)
    targets, rotations = all_episodes(val, all_rotations=False)
    outcome = run_episodes(val, SumStub(), targets, rotations, greedy_actions(result.network))
    takes_three_and_stops = (outcome.slots[:, 1] == 3) & (outcome.views == 2)
    assert takes_three_and_stops.mean() > 0.8
    assert outcome.correct.mean() >= 0.95
    assert result.val_metrics["accuracy"] >= 0.95 and result.val_metrics["mean_reward"] > 8.0
    first_train = next(r for r in result.log_rows if r["split"] == "train")
    assert first_train["accuracy"] < 0.9  # it was learned, not given


def test_run_writes_checkpoint_log_curve_and_provenance(informative_run):
    """The run writes weights, a sidecar with provenance, the CSV log and the learning-curve PNG;
    the selected step is the best validation return."""
    result, out = informative_run
    sidecar = json.loads(out.with_suffix(".json").read_text())
    for key in ("weights_sha256", "dqn_config", "network_config", "data", "seed", "commit", "device",
                "environment_steps", "gradient_steps", "wall_time_s", "val_metrics", "selected_step", "classifier"):
        assert key in sidecar, key
    assert sidecar["environment_steps"] >= SHORT_RUN.total_steps
    assert sidecar["data"]["train"]["target_count"] == 64
    val_rows = [r for r in result.log_rows if r["split"] == "val"]
    assert sidecar["val_metrics"]["mean_reward"] == max(r["return"] for r in val_rows)
    log = out.with_suffix(".train-log.csv").read_text().splitlines()
    assert log[0].startswith("step,split,episodes,return,accuracy") and len(log) == len(result.log_rows) + 1
    assert out.with_suffix(".train-curve.png").stat().st_size > 10_000


def test_checkpoint_round_trip_and_corruption(tmp_path):
    """A saved network loads with identical Q-values; corrupted or mismatched files are refused
    with one line."""
    network = random_network(class_prob_input=True)
    network.set_feature_statistics(np.random.default_rng(0).normal(size=(20, K, 8)))
    path = save_policy_checkpoint(network, tmp_path / "p.pt", provenance={"seed": 3})
    loaded = load_policy_checkpoint(tmp_path / "p.json")
    data = DeviceFeatures(random_table(4))
    slots = torch.tensor([[0, 2, -1, -1, -1, -1], [0, -1, -1, -1, -1, -1]])
    probs = torch.softmax(torch.randn(2, 5), 1)
    args = (data, torch.tensor([1, 3]), torch.tensor([0, 4]), slots, probs)
    assert torch.equal(state_q_values(network, *args), state_q_values(loaded.network, *args))
    assert loaded.sidecar["seed"] == 3 and loaded.network.config == network.config

    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "p.pt").write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupted or was replaced") as error:
        load_policy_checkpoint(path)
    assert "\n" not in str(error.value)
    (tmp_path / "p.json").unlink()
    with pytest.raises(CheckpointError, match="not found"):
        load_policy_checkpoint(path)
    (tmp_path / "c.json").write_text(json.dumps({"format": "learn.checkpoint/1"}))
    with pytest.raises(CheckpointError, match="classifier checkpoint"):
        load_policy_checkpoint(tmp_path / "c.json")


@pytest.mark.parametrize("options", [{}, {"class_prob_input": True, "dueling": True}])
def test_padded_q_network_is_gcnconv_message_passing(options):
    """The Q-network's batched K x K convolution gives GCNConv's message passing over the AVG's
    edges (torch_geometric, normalize=True, no added self loops), mean and max pooled: the same
    Q-values and the same gradients, for view sets of every size and order."""
    from learn.classifiers.avg import wrap_angle_rad

    torch.manual_seed(3)
    config = QNetworkConfig(feature_dim=8, view_count=K, class_count=5, hidden=16, **options)
    network = ViewQNetwork(config)
    data = DeviceFeatures(random_table(target_count=40, seed=4, jitter_rad=0.3))
    generator = torch.Generator().manual_seed(5)
    count = 300
    target = torch.randint(40, (count,), generator=generator)
    rotation = torch.randint(K, (count,), generator=generator)
    sizes = torch.randint(1, K + 1, (count,), generator=generator)
    order = torch.stack([torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(K - 1, generator=generator)])
                         for _ in range(count)])
    slots = torch.where(torch.arange(K)[None, :] < sizes[:, None], order, torch.full_like(order, -1))
    probs = torch.softmax(torch.randn(count, 5, generator=generator), 1) if config.class_prob_input else None
    visited = visited_from_slots(slots, K)

    def reference() -> torch.Tensor:
        features, angles, batch = data.gather_nodes(target, rotation, slots)
        x = (features - network.feature_mean) / network.feature_scale
        x = torch.cat([x, torch.cos(angles)[:, None], torch.sin(angles)[:, None]], dim=1)
        edge_index, edge_weight = network.avg(angles, batch, count)
        nodes = torch.relu(network.conv(x, edge_index, edge_weight))  # torch_geometric's GCNConv.forward
        sizes_f = torch.bincount(batch, minlength=count).float()[:, None]
        mean = torch.zeros(count, nodes.shape[1]).index_add_(0, batch, nodes) / sizes_f
        maximum = torch.stack([nodes[batch == g].amax(0) for g in range(count)])
        graph = [mean, maximum, visited.float()] + ([probs] if probs is not None else [])
        hidden = torch.relu(network.fc1(torch.cat(graph, 1)))
        advantage = network.fc2(hidden)
        if network.value is None:
            return advantage
        return network.value(hidden) + advantage - advantage.mean(1, keepdim=True)

    expected = reference()
    padded = state_q_values(network, data, target, rotation, slots, probs)
    flat = network(*data.gather_nodes(target, rotation, slots), count, visited, probs)
    assert torch.allclose(padded, expected, atol=1e-5, rtol=1e-5)
    assert torch.allclose(flat, expected, atol=1e-5, rtol=1e-5)
    # Edge weights: the padded matrix holds the sparse edge list's values, 0 across padding.
    features, angles, captured = data.gather_padded(target, rotation, slots)
    weights = network.avg.dense_weights(angles, captured)
    assert (weights[~(captured[:, :, None] & captured[:, None, :])] == 0).all()
    assert torch.allclose(weights[0, 0, 0], torch.sigmoid(network.avg.mlp(torch.tensor([0.0, 0.0, 0.0]))).squeeze())
    if int(sizes[0]) > 1:
        delta = wrap_angle_rad(angles[0, 1] - angles[0, 0])  # edge 1 -> 0: theta_1 - theta_0, i = 0, j = 1
        assert torch.allclose(weights[0, 0, 1], torch.sigmoid(network.avg.mlp(torch.stack([delta, torch.tensor(0.0), torch.tensor(1.0)]))).squeeze())
    # The same gradients for every parameter.
    grads = []
    for q in (lambda: state_q_values(network, data, target, rotation, slots, probs), reference):
        network.zero_grad()
        (q() * torch.linspace(-1, 1, K + 1)).sum().backward()
        grads.append([parameter.grad.clone() for parameter in network.parameters()])
    for padded_grad, reference_grad in zip(*grads):
        assert torch.allclose(padded_grad, reference_grad, atol=1e-5, rtol=1e-4)


def test_masking_never_selects_a_captured_slot():
    """Masked greedy actions and random exploration never choose a captured slot (random Q-values,
    many random visited masks); STOP stays available when every slot is captured."""
    generator = torch.Generator().manual_seed(0)
    visited = torch.rand(5000, K, generator=generator) < 0.6
    visited[:, 0] = True
    visited[:10] = True
    greedy = masked_q_values(torch.randn(5000, K + 1, generator=generator) * 100, visited).argmax(1)
    explore = random_valid_actions(visited, generator)
    for actions in (greedy, explore):
        chosen = actions.clamp(max=K - 1)
        assert not (visited.gather(1, chosen[:, None]).squeeze(1) & (actions < K)).any()
        assert (actions[:10] == STOP).all()
    assert set(explore.tolist()) == set(range(1, K + 1))


def test_greedy_policy_never_repeats_a_view_in_episodes():
    """Untrained networks (random Q-values) acting greedily with the mask never revisit a slot on
    every episode of a table; the chooser is checked at every step."""
    data, classifier = random_table(10, seed=4), tiny_classifier(seed=1)
    for seed in range(3):
        choose = greedy_actions(random_network(seed=seed))

        def checked(env: VectorViewSelectionEnv, episodes: torch.Tensor) -> torch.Tensor:
            actions = choose(env, episodes)
            capture = env.active & (actions < K)
            assert not env.visited.gather(1, actions.clamp(max=K - 1)[:, None]).squeeze(1)[capture].any()
            return actions

        targets, rotations = all_episodes(data)
        outcome = run_episodes(data, classifier, targets, rotations, checked)
        for row, views in zip(outcome.slots, outcome.views):
            assert len(set(row[:views].tolist())) == views and row[0] == 0


@pytest.mark.parametrize("options", [
    pytest.param({"double_dqn": True}, id="double-dqn"),
    pytest.param({"class_prob_input": True, "all_rotations": True, "tau": 0.5}, id="class-probs-polyak"),
    pytest.param({"dueling": True, "n_step": 3}, id="dueling-n-step"),
])
def test_training_options_run(tmp_path, options):
    """Double DQN, classifier-probability inputs, Polyak target updates, the dueling head and
    n-step returns train end to end."""
    cfg = dataclasses.replace(SHORT_RUN, total_steps=640, learning_starts=64, log_every_steps=320,
                              eval_every_steps=640, **options)
    result = train_dqn(cfg, random_table(6, seed=0), random_table(3, seed=1), tiny_classifier(),
                       out_path=tmp_path / "v.pt")
    assert math.isfinite(result.log_rows[-2]["loss"])
    loaded = load_policy_checkpoint(tmp_path / "v.pt")
    assert loaded.network.config.class_prob_input == options.get("class_prob_input", False)
    assert loaded.sidecar["dqn_config"]["double_dqn"] == options.get("double_dqn", False)


def test_aspect_input_reads_the_targets_orientation_in_the_first_contacts_frame():
    """With ``aspect_input`` the Q-network's aspect estimate is the doubled-angle unit vector of the
    target's yaw relative to the first contact's heading, whichever views are captured and in
    whichever order: each view's estimate (its aspect, in its own heading's frame) rotated by its
    angle from the first contact agrees with the others (resultant length near 1) and with the truth.
    A rotation of the wrong sense would scatter them (the headings are 60 deg apart +- 15 deg)."""
    from learn.analysis.choosers import aspect_error_deg
    from learn.classifiers.aspect_readout import apply_aspect_readout, fit_aspect_readout

    table = aspect_table(200, seed=3)
    views = table.features.reshape(-1, table.feature_dim)
    readout = fit_aspect_readout(views, table.aspect_deg.reshape(-1))
    assert np.median(aspect_error_deg(apply_aspect_readout(readout, views), table.aspect_deg.reshape(-1))) < 2.0
    network = random_network(aspect_input=True)
    network.set_aspect_readout(readout)
    data = DeviceFeatures(table)
    generator = torch.Generator().manual_seed(1)
    count = 400
    target, rotation = torch.randint(200, (count,), generator=generator), torch.randint(K, (count,), generator=generator)
    sizes = torch.randint(1, K + 1, (count,), generator=generator)
    order = torch.stack([torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(K - 1, generator=generator)])
                         for _ in range(count)])
    slots = torch.where(torch.arange(K)[None, :] < sizes[:, None], order, torch.full_like(order, -1))
    estimate = network.aspect_estimate(*data.gather_padded(target, rotation, slots)).numpy()
    first_contact = table.aspect_deg[target.numpy(), rotation.numpy()]  # yaw - the first contact's heading
    assert np.linalg.norm(estimate, axis=1).min() > 0.97
    assert aspect_error_deg(estimate, first_contact).max() < 6.0
    # the estimate changes the Q-values: it is an input, not a passenger
    visited = visited_from_slots(slots, K)
    with torch.no_grad():
        q = network.forward_padded(*data.gather_padded(target, rotation, slots), visited)
        network.aspect_readout[-1] += 5.0
        assert not torch.allclose(q, network.forward_padded(*data.gather_padded(target, rotation, slots), visited))


def test_aspect_input_trains_round_trips_and_needs_the_tables_aspects(tmp_path):
    """A V-QF run with ``aspect_input`` fits its readout on the training table, keeps it in the
    checkpoint (the loaded network gives the same Q-values) and is refused, in one line, on a
    table without aspects."""
    cfg = dataclasses.replace(SHORT_RUN, total_steps=640, learning_starts=64, log_every_steps=320,
                              eval_every_steps=640, aspect_input=True, all_rotations=True)
    train = aspect_table(12, seed=0)
    result = train_dqn(cfg, train, aspect_table(6, seed=1), tiny_classifier(), out_path=tmp_path / "v.pt")
    assert math.isfinite(result.log_rows[-2]["loss"])
    readout = result.network.aspect_readout
    assert readout.abs().sum() > 0
    loaded = load_policy_checkpoint(tmp_path / "v.pt")
    assert loaded.network.config.aspect_input and torch.equal(loaded.network.aspect_readout, readout.cpu())
    data = DeviceFeatures(train)
    target, rotation = torch.arange(12), torch.zeros(12, dtype=torch.long)
    slots = torch.full((12, K), -1, dtype=torch.long)
    slots[:, 0] = 0
    torch.testing.assert_close(state_q_values(loaded.network.eval(), data, target, rotation, slots),
                               state_q_values(result.network.eval().cpu(), data, target, rotation, slots))
    with pytest.raises(ConfigError, match="aspect_deg"):
        train_dqn(cfg, random_table(6, seed=0), random_table(3, seed=1), tiny_classifier(), out_path=tmp_path / "w.pt")


def test_replay_buffer_ring_and_sample():
    """The ring overwrites the oldest transitions; samples come back with their fields intact."""
    buffer = ReplayBuffer(5, K, class_count=2)
    for start in (0, 3):
        count = 3
        target = torch.arange(start, start + count)
        slots = torch.full((count, K), -1)
        slots[:, 0] = 0
        buffer.add(target, target % K, slots, torch.full((count, 2), 0.25), target % (K + 1), target.float(),
                   slots, torch.full((count, 2), 0.5), target % 2 == 0)
    assert len(buffer) == 5 and buffer.added == 6 and buffer.position == 1
    sample = buffer.sample(200, torch.Generator().manual_seed(0))
    assert set(sample.target.tolist()) == {1, 2, 3, 4, 5}  # transition 0 was overwritten
    assert torch.equal(sample.reward, sample.target.float()) and torch.equal(sample.rotation, sample.target % K)
    assert torch.equal(sample.done, sample.target % 2 == 0)
    assert torch.allclose(sample.next_probs, torch.full((200, 2), 0.5))


def test_time_limit_stops_early_and_keeps_a_policy(tmp_path):
    """A run whose time limit is already past stops after its first iteration, evaluates once and
    still writes a checkpoint whose sidecar records the steps actually taken."""
    cfg = dataclasses.replace(SHORT_RUN, time_limit_s=1e-6, learning_starts=0)
    train_dqn(cfg, informative_table(16, seed=0), informative_table(8, seed=1), SumStub(), out_path=tmp_path / "q.pt")
    sidecar = json.loads((tmp_path / "q.json").read_text())
    assert sidecar["environment_steps"] == cfg.env_count and sidecar["selected_step"] == cfg.env_count
    assert sidecar["gradient_steps"] > 0
    assert load_policy_checkpoint(tmp_path / "q.pt", device="cpu").network is not None


@pytest.mark.parametrize("time_limit_s", [1e-6, 0.05], ids=["limit-already-past", "limit-inside-warm-up"])
def test_time_limit_that_cannot_reach_the_first_gradient_step_is_refused(tmp_path, time_limit_s):
    """A run whose time limit ends inside its random warm-up (``learning_starts``) would save a policy
    that never learned (0 gradient steps, NaN loss): it is refused with one line naming the fields,
    early (projected from the first iterations' rate) or at the latest when the time runs out, and
    writes nothing."""
    cfg = dataclasses.replace(SHORT_RUN, time_limit_s=time_limit_s, learning_starts=10**9, total_steps=10**10)
    with pytest.raises(ConfigError, match=r"time_limit_s = .* cannot reach the first gradient step.*learning_starts"):
        train_dqn(cfg, informative_table(16, seed=0), informative_table(8, seed=1), SumStub(),
                  out_path=tmp_path / "q.pt")
    assert not any(tmp_path.iterdir())


def test_config_validation_and_schedule():
    """Invalid settings raise one-line ConfigErrors; the epsilon schedule is linear then flat."""
    for bad in ({"total_steps": 0}, {"gamma": 1.5}, {"tau": 0.0}, {"env_count": 10, "buffer_size": 5},
                {"end_epsilon": -0.1}, {"time_limit_s": 0.0}):
        with pytest.raises(ConfigError):
            DQNConfig(**bad)
    assert linear_schedule(1.0, 0.1, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.1, 100, 50) == pytest.approx(0.55)
    assert linear_schedule(1.0, 0.1, 100, 500) == pytest.approx(0.1)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_training_on_cuda(tmp_path):
    """The same short run trains on CUDA and its checkpoint loads on the CPU."""
    cfg = dataclasses.replace(SHORT_RUN, device="cuda")
    result = train_dqn(cfg, informative_table(64, seed=0), informative_table(48, seed=1), SumStub(),
                       out_path=tmp_path / "cuda.pt")
    assert result.val_metrics["accuracy"] >= 0.9
    assert load_policy_checkpoint(tmp_path / "cuda.pt", device="cpu").network.fc2.weight.device.type == "cpu"
