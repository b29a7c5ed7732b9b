"""Tests of the view policies (``learn.rl.policies``) and their CLI (``learn.cli.policy``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from learn.classifiers.checkpoint import save_checkpoint
from learn.classifiers.features import FeatureSet, all_episodes
from learn.classifiers.export_features import FEATURES_FORMAT
from learn.classifiers.frozen import FrozenClassifier
from learn.rl.policies import (
    ExhaustivePolicy,
    MatchedRandomPolicy,
    OraclePolicy,
    RandomViewsPolicy,
    VQFPolicy,
    evaluate_policies,
    ordered_sequences,
)
from learn.cli.policy import main
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_dqn import random_network
from test_learn_env import K, SlotStub, random_table, slot_table, tiny_classifier


@pytest.fixture(scope="module")
def problem():
    """12 random targets, every first view (72 episodes), a random GMVATR+AVG head, all policies."""
    data, classifier = random_table(12, seed=11, jitter_rad=0.05), tiny_classifier(seed=3)
    vqf = VQFPolicy(random_network(seed=5), data, classifier)
    policies = [vqf, RandomViewsPolicy(data), MatchedRandomPolicy(vqf), ExhaustivePolicy(data),
                OraclePolicy(data, classifier, graphs_per_batch=5000)]
    targets, rotations = all_episodes(data)
    evaluation = evaluate_policies(policies, data, classifier, targets=targets, rotations=rotations, seed=1)
    return data, classifier, policies, evaluation


def test_ordered_sequences_count_and_order():
    """326 sequences for K = 6, slot 0 first, distinct slots, by length then lexicographically."""
    sequences = ordered_sequences(K)
    assert len(sequences) == sum(math.perm(K - 1, j) for j in range(K)) == 326
    assert sequences[:3] == [(0,), (0, 1), (0, 2)] and sequences[-1] == (0, 5, 4, 3, 2, 1)
    assert all(s[0] == 0 and len(set(s)) == len(s) for s in sequences)
    assert sequences == sorted(sequences, key=lambda s: (len(s), s))


def test_oracle_is_never_beaten(problem):
    """On the same episodes no policy is right with fewer views than the oracle: per episode, and
    so for every view budget b the oracle has the most episodes right within b views."""
    _, _, _, evaluation = problem
    oracle = evaluation.outcomes["oracle"]
    for name, outcome in evaluation.outcomes.items():
        right = outcome.correct
        assert (oracle.correct[right]).all(), name
        assert (oracle.views[right] <= outcome.views[right]).all(), name
        within = np.array(evaluation.metrics[name]["correct_within_views"])
        assert (np.array(evaluation.metrics["oracle"]["correct_within_views"]) >= within - 1e-12).all(), name
    assert 0.0 < evaluation.metrics["oracle"]["accuracy"] < 1.0  # the check is not vacuous
    assert evaluation.metrics["oracle"]["accuracy"] > evaluation.metrics["exh"]["accuracy"]


def test_oracle_matches_brute_force(problem):
    """The oracle's choice equals a brute-force search with the frozen classifier, one view set at
    a time: shortest right sequence, lexicographically first, else all K in order."""
    data, classifier, policies, evaluation = problem
    frozen = FrozenClassifier(classifier)
    oracle = evaluation.outcomes["oracle"]
    for episode in range(0, oracle.targets.size, 7):
        target, rotation = int(oracle.targets[episode]), int(oracle.rotations[episode])
        features, angles = data.slot_views(target, rotation)
        best = next((s for s in ordered_sequences(K)
                     if int(np.argmax(frozen.predict_proba(features[list(s)], angles[list(s)])))
                     == int(data.classes[target])), tuple(range(K)))
        assert tuple(oracle.slots[episode, :oracle.views[episode]].tolist()) == best
    right = oracle.correct
    assert (oracle.episode_return[right] == 10.0).all()  # every earlier prefix is wrong: no view penalty
    assert (oracle.views[~right] == K).all()


def test_baseline_view_counts(problem):
    """All policies start at slot 0 and never repeat; EXH takes K, RAND1 1..K, RAND2 V-QF's count."""
    _, _, _, evaluation = problem
    outcomes = evaluation.outcomes
    for outcome in outcomes.values():
        assert (outcome.slots[:, 0] == 0).all()
        for row, views in zip(outcome.slots, outcome.views):
            assert len(set(row[:views].tolist())) == views and (row[views:] == -1).all()
    assert (outcomes["exh"].views == K).all()
    assert set(outcomes["rand1"].views.tolist()) <= set(range(1, K + 1)) and len(set(outcomes["rand1"].views)) > 2
    assert np.array_equal(outcomes["rand2"].views, outcomes["v-qf"].views)
    assert evaluation.metrics["exh"]["average_views"] == K


def test_planner_protocol_matches_batch_choice(problem):
    """Driven step by step through reset / next_view, as the survey planner does, every policy
    flies exactly the views its batch method chooses for the bound episode."""
    from planning.policies import ViewContext, ViewPolicy

    data, _, policies, _ = problem
    rows, rotations = np.array([4, 7, 2]), np.array([0, 3, 5])
    for policy in policies:
        assert isinstance(policy, ViewPolicy)
        policy.bind_targets(rows, rotations)
        for index in range(rows.size):
            context = ViewContext(index, K, tuple(2 * math.pi * s / K for s in range(K)), (0.0, 0.0), 0.0)
            policy.reset(index, np.random.default_rng([9, index]))
            captured: list[int] = []
            while len(captured) < K:
                slot = policy.next_view(list(captured), context)
                if slot is None:
                    break
                assert slot not in captured and (captured or slot == 0)
                captured.append(slot)
            expected = policy.select_views(rows[index:index + 1], rotations[index:index + 1],
                                           np.random.default_rng([9, index]))
            assert captured == expected.slots[0, :expected.counts[0]].tolist(), policy.name


def test_unbound_rotation_comes_from_the_planner_context(problem):
    """Bound to rows only, a policy takes each target's first-view rotation from the planner's
    ``context.first_ring_index``."""
    from types import SimpleNamespace

    data, _, policies, _ = problem
    vqf, exhaustive = policies[0], policies[3]
    vqf.bind_targets([5])
    for ring in range(K):
        vqf.reset(0, np.random.default_rng(0))
        context = SimpleNamespace(view_count=K, first_ring_index=ring)
        captured = []
        while (slot := vqf.next_view(captured, context)) is not None and len(captured) < K:
            captured.append(slot)
        expected = vqf.select_views(np.array([5]), np.array([ring]))
        assert captured == expected.slots[0, :expected.counts[0]].tolist()
    assert exhaustive.bind_targets([1]).episode_of(0, first_ring_index=4) == (1, 4)
    assert exhaustive.bind_targets([1], [2]).episode_of(0, first_ring_index=4) == (1, 2)


def test_policies_fly_a_survey():
    """A V-QF policy bound to table rows runs inside the planner's adaptive survey."""
    from planning import SurveyConfig, simulate_asr

    data = slot_table(3)
    vqf = VQFPolicy(random_network(feature_dim=K, class_count=2, seed=2), data, SlotStub(3)).bind_targets([0, 1, 2])
    config = SurveyConfig.paper()
    layout = np.array([[300.0, 400.0], [700.0, 650.0], [900.0, 200.0]])
    result = simulate_asr(layout, vqf, config)
    assert all(record.captured_slots and record.captured_slots[0] == 0 for record in result.targets)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def write_feature_table(path, data: FeatureSet, split: str, sha256: str) -> None:
    """A minimal learn.features/1 table (what the policy commands read)."""
    np.savez_compressed(path, format=np.array(FEATURES_FORMAT), model_kind=np.array("gmvatr-avg"),
                        checkpoint_sha256=np.array(sha256), split=np.array(split),
                        class_names=np.array(["a", "b", "c", "d", "e"]), classes=data.classes,
                        angles_rad=data.angles_rad, features=data.features.astype(np.float16))


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    """A saved (untrained) tiny classifier and train / val / test feature tables exported from it."""
    root = tmp_path_factory.mktemp("policy-cli")
    save_checkpoint(tiny_classifier(seed=4), root / "clf.pt", provenance={"commit": "test"}, dtype="float32")
    sha256 = json.loads((root / "clf.json").read_text())["weights_sha256"]
    for split, seed in (("train", 0), ("val", 1), ("test", 2)):
        write_feature_table(root / f"{split}.npz", random_table(8, seed=seed), split, sha256)
    return root


def test_cli_train_and_evaluate_policy(cli_files, capsys):
    """train-policy on feature tables writes a checkpoint with the classifier's provenance;
    evaluate-policy --baselines reports the five policies and writes JSON."""
    root = cli_files
    assert main(["train-policy", "--classifier", str(root / "clf.pt"), "--features-train", str(root / "train.npz"),
                 "--features-val", str(root / "val.npz"), "--out", str(root / "out" / "vqf.pt"), "--steps", "1024",
                 "--envs", "64", "--batch-size", "64", "--learning-starts", "128", "--eval-every", "512",
                 "--log-every", "256", "--device", "cpu", "--seed", "3", "--no-progress"]) == 0
    assert "val (greedy, 48 episodes)" in capsys.readouterr().out
    sidecar = json.loads((root / "out" / "vqf.json").read_text())
    assert sidecar["classifier"]["path"] == "../clf.pt" and sidecar["seed"] == 3
    assert sidecar["data"]["train"]["checkpoint_sha256"] == sidecar["classifier"]["weights_sha256"]
    assert main(["evaluate-policy", "--policy", str(root / "out" / "vqf.pt"), "--split", "test",
                 "--features", str(root / "test.npz"), "--baselines", "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "oracle" in printed and "paper acc" in printed
    result = json.loads((root / "out" / "vqf.eval-test.json").read_text())
    assert list(result["metrics"]) == ["v-qf", "rand1", "rand2", "exh", "oracle"]
    assert result["episodes"]["count"] == 8 * K and result["paper_table_ii"]["v-qf"]["average_views"] == 1.18
    oracle_accuracy = result["metrics"]["oracle"]["accuracy"]
    assert all(m["accuracy"] <= oracle_accuracy for m in result["metrics"].values())


def test_cli_train_policy_group(cli_files, capsys):
    """Several --classifier / tables / --out / --seed train a group at once: each run writes its own
    checkpoint, whose sidecar records its seed, its classifier and the group."""
    root = cli_files
    tables = ["--features-train", str(root / "train.npz"), str(root / "train.npz"),
              "--features-val", str(root / "val.npz"), str(root / "val.npz"),
              "--features-test", str(root / "test.npz"), str(root / "test.npz")]
    assert main(["train-policy", "--classifier", str(root / "clf.pt"), str(root / "clf.pt"), *tables,
                 "--out", str(root / "g" / "a.pt"), str(root / "g" / "b.pt"), "--seed", "3", "4", "--steps", "1024",
                 "--envs", "64", "--batch-size", "64", "--learning-starts", "128", "--eval-every", "512",
                 "--log-every", "256", "--device", "cpu", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "a.pt val (greedy, 48 episodes)" in printed and "b.pt val (greedy, 48 episodes)" in printed
    for name, seed, index in (("a", 3, 0), ("b", 4, 1)):
        sidecar = json.loads((root / "g" / f"{name}.json").read_text())
        assert sidecar["seed"] == seed and sidecar["group"] == {"size": 2, "index": index, "seeds": [3, 4]}
        assert sidecar["classifier"]["path"] == "../clf.pt" and "policy_train_vs_test_gap" in sidecar["leakage"]


@pytest.mark.parametrize("argv, message", [
    pytest.param(["train-policy", "--classifier", "missing.pt", "--features-train", "t.npz", "--features-val", "v.npz",
                  "--out", "o.pt", "--device", "cpu"], "not found", id="missing-classifier"),
    pytest.param(["train-policy", "--classifier", "c.pt", "--data", "d", "--features-train", "t.npz",
                  "--out", "o.pt", "--device", "cpu"], "not both", id="data-and-tables"),
    pytest.param(["train-policy", "--classifier", "c.pt", "--features-train", "t.npz", "--out", "o.pt",
                  "--device", "cpu"], "go together", id="train-table-alone"),
    pytest.param(["train-policy", "--classifier", "c.pt", "--data", "d", "--out", "o.ckpt", "--device", "cpu"],
                 ".pt", id="out-suffix"),
    pytest.param(["train-policy", "--classifier", "c.pt", "--data", "d", "--out", "o.pt", "--steps", "ten"],
                 "invalid int", id="steps-not-int"),
    pytest.param(["train-policy", "--classifier", "c.pt", "c.pt", "--features-train", "t.npz", "--features-val",
                  "v.npz", "--out", "a.pt", "b.pt", "--device", "cpu"], "--features-train names 1 for 2 runs", id="group-tables"),
    pytest.param(["train-policy", "--classifier", "c.pt", "c.pt", "--data", "d", "--out", "a.pt", "b.pt",
                  "--device", "cpu"], "instead of --data", id="group-data"),
    pytest.param(["train-policy", "--classifier", "c.pt", "--features-train", "t.npz", "--features-val", "v.npz",
                  "--out", "a.pt", "--seed", "1", "2", "--device", "cpu"], "--seed names 2 for 1 run ", id="group-seeds"),
    pytest.param(["evaluate-policy", "--policy", "missing.pt", "--features", "f.npz", "--device", "cpu"],
                 "not found", id="missing-policy"),
    pytest.param(["evaluate-policy", "--policy", "p.pt", "--device", "cpu"], "--data DIR or --features",
                 id="no-data"),
    pytest.param(["evaluate-policy", "--policy", "p.pt", "--features", "f.npz", "--split", "dev"],
                 "invalid choice", id="bad-split"),
    pytest.param(["train-policy", "--classifier", "c.pt", "--data", "d", "--out", "o.pt", "--device", "tpu"],
                 "--device", id="bad-device"),
])
def test_cli_user_errors_exit_2_with_one_line(argv, message, capsys, tmp_path, monkeypatch):
    """User mistakes exit with status 2 and print exactly one ``error: ...`` line to stderr."""
    monkeypatch.chdir(tmp_path)
    try:
        status = main(argv)
    except SystemExit as exit_:
        status = exit_.code
    assert status == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines


def test_cli_refuses_features_of_another_classifier(cli_files, capsys, tmp_path):
    """Feature tables exported from other weights than --classifier are refused with one line that
    names the flag (the library names the argument, features_train; the CLI translates it)."""
    root = cli_files
    write_feature_table(tmp_path / "other.npz", random_table(8), "train", "f" * 64)
    status = main(["train-policy", "--classifier", str(root / "clf.pt"),
                   "--features-train", str(tmp_path / "other.npz"), "--features-val", str(root / "val.npz"),
                   "--out", str(tmp_path / "v.pt"), "--device", "cpu"])
    assert status == 2
    error = capsys.readouterr().err.strip()
    assert error.count("\n") == 0 and error.startswith("error: --features-train ") and "same classifier" in error
    assert "features_train" not in error


def _train_policy_args(*extra: str):
    from learn.cli.policy import build_parser

    return build_parser().parse_args(["train-policy", "--classifier", "c.pt", "--data", "d", "--out", "o.pt",
                                      *extra])


def test_train_policy_flags_take_dqn_config_defaults():
    """Without flags, train-policy's config is DQNConfig's defaults (the one place they are typed)."""
    from learn.cli.base import config_kwargs
    from learn.rl.dqn import DQNConfig
    from learn.cli.policy import DQN_FLAGS

    args = _train_policy_args()
    assert DQNConfig(**config_kwargs(args, DQN_FLAGS)) == DQNConfig()
    assert args.total_steps == 3_500_000 and args.learning_rate == 5e-4
    assert not hasattr(args, "all_rotations")  # a switch not given leaves the dataclass's default


def test_train_policy_help_is_the_config_fields_docstrings(capsys):
    """--help shows each field's docstring and default; switches show no misleading default."""
    from learn.cli.policy import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["train-policy", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--lr LR Adam step size (default: 0.0005)" in text
    assert "--no-progress no progress bar --no-cuda-graph on CUDA, launch" in text
    assert "instead of replaying it as one captured CUDA graph --encode-batch-size" in text


def test_train_policy_flags_set_their_fields():
    """Each flag sets its own field, values parsed with the field's type; switches flip the default."""
    from learn.cli.base import config_kwargs
    from learn.rl.dqn import DQNConfig
    from learn.cli.policy import DQN_FLAGS

    args = _train_policy_args("--steps", "2048", "--lr", "0.001", "--time-limit", "12.5", "--double",
                              "--first-view-only", "--no-progress", "--eval-every", "512", "--no-cuda-graph")
    cfg = DQNConfig(**config_kwargs(args, DQN_FLAGS))
    assert cfg.cuda_graph is False and DQNConfig().cuda_graph is True
    assert (cfg.total_steps, cfg.learning_rate, cfg.time_limit_s, cfg.eval_every_steps) == (2048, 0.001, 12.5, 512)
    assert isinstance(cfg.total_steps, int)
    assert cfg.double_dqn is True and cfg.all_rotations is False and cfg.progress is False
    assert cfg.env_count == DQNConfig().env_count  # untouched fields keep their defaults


def test_train_policy_convergence_flags_set_their_fields():
    """The budget, schedule, n-step, dueling and plateau flags set their DQNConfig fields; 0 turns
    the plateau stop and the fixed exploration schedule off (None), as the dataclass spells it."""
    from learn.cli.base import config_kwargs
    from learn.rl.dqn import DQNConfig
    from learn.cli.policy import DQN_FLAGS

    args = _train_policy_args("--gradient-steps", "100", "--n-step", "3", "--dueling", "--plateau-patience", "0",
                              "--exploration-steps", "0", "--plateau-min-delta", "0.5")
    cfg = DQNConfig(**config_kwargs(args, DQN_FLAGS))
    assert (cfg.gradient_steps, cfg.n_step, cfg.dueling, cfg.plateau_min_delta) == (100, 3, True, 0.5)
    assert cfg.plateau_patience is None and cfg.exploration_steps is None
    assert cfg.decay_steps == cfg.exploration_fraction * cfg.iterations * cfg.env_count
    defaults = DQNConfig(**config_kwargs(_train_policy_args(), DQN_FLAGS))
    assert (defaults.plateau_patience, defaults.exploration_steps) == (DQNConfig().plateau_patience,
                                                                       DQNConfig().exploration_steps)


def _fly(policy, rng, view_count=K):
    """The slots a policy flies for one target, driven as the survey planner drives it."""
    from learn.rl.view_policies import ViewContext

    context = ViewContext(0, view_count, tuple(2 * math.pi * s / view_count for s in range(view_count)), (0.0, 0.0),
                          0.0, first_ring_index=0)
    policy.reset(0, rng)
    captured: list[int] = []
    while len(captured) < view_count and (slot := policy.next_view(list(captured), context)) is not None:
        captured.append(slot)
    return captured


@pytest.mark.parametrize("count", range(1, K + 1))
def test_rand2_flies_what_random_k_flies_with_the_matched_count(count):
    """RAND2 (MatchedRandomK) is RandomK with the count taken from the matched policy: the same
    slots from the same generator, starting at slot 0, none repeated."""
    from learn.rl.view_policies import MatchedRandomK, RandomK

    for seed in range(5):
        matched = _fly(MatchedRandomK(lambda target, context: count), np.random.default_rng(seed))
        fixed = _fly(RandomK(count), np.random.default_rng(seed))
        assert matched == fixed and len(matched) == count and matched[0] == 0 and len(set(matched)) == count


def test_rand1_counts_are_uniform_over_1_to_k():
    """RAND1 (RandomK without k) draws its view count uniformly in 1..K, per target generator."""
    from learn.rl.view_policies import RandomK

    counts = np.bincount([len(_fly(RandomK(None), np.random.default_rng([3, n]))) for n in range(3000)],
                         minlength=K + 1)
    assert counts[0] == 0
    expected = 3000 / K
    assert np.all(np.abs(counts[1:] - expected) < 5 * np.sqrt(expected))  # 5 sigma of a binomial count
