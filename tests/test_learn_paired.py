"""Tests of the paired comparisons (``learn.analysis.paired``), the reference policies
(``learn.rl.reference_policies``) and the summary (``learn.analysis.summary``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from learn.classifiers.checkpoint import save_checkpoint
from learn.rl.policy_checkpoint import save_policy_checkpoint
from learn.cli.main import main
from learn.classifiers.features import FeatureSet, all_episodes
from learn.analysis.paired import (
    bootstrap_mean_ci,
    paired_difference,
    per_target_balanced_accuracy,
    per_target_means,
    pooled_difference,
)
from learn.rl.reference_policies import (
    ConfidenceStopPolicy,
    PoseAwarePolicy,
    UnmaskedRandomPolicy,
    aspect_bins_of_episodes,
    best_fixed_order,
    threshold_for_views,
)
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_dqn import random_network
from test_learn_env import K, SumStub, informative_table, random_table, ring_angles, tiny_classifier
from test_learn_policies import write_feature_table


def _episodes(rng, target_count, p_a, p_b, per_target=6):
    targets = np.repeat(np.arange(target_count), per_target)
    return rng.random(targets.size) < p_a, rng.random(targets.size) < p_b, targets


def test_bootstrap_recovers_a_known_difference():
    """A right with p = 0.8, B with p = 0.7 on 1,000 targets x 6 episodes: the mean is within
    0.02 of 0.1, the 95% interval holds 0.1 and not 0, and the same seed gives the same interval."""
    correct_a, correct_b, targets = _episodes(np.random.default_rng(0), 1000, 0.8, 0.7)
    result = paired_difference(correct_a, correct_b, targets, resamples=2000, seed=4)
    assert abs(result["mean"] - 0.1) < 0.02
    low, high = result["ci95"]
    assert low < 0.1 < high and low > 0 and high - low < 0.06
    assert paired_difference(correct_a, correct_b, targets, resamples=2000, seed=4)["ci95"] == result["ci95"]


def test_bootstrap_interval_covers_the_truth_about_95_percent_of_the_time():
    """Over 200 independent synthetic test sets with a true difference of 0.05, the interval holds
    the truth in 90% to 99% of them (binomial spread around 95% at n = 200 is +-3%)."""
    rng = np.random.default_rng(1)
    hits = 0
    for repetition in range(200):
        correct_a, correct_b, targets = _episodes(rng, 200, 0.75, 0.70, per_target=3)
        low, high = paired_difference(correct_a, correct_b, targets, resamples=400, seed=repetition)["ci95"]
        hits += low <= 0.05 <= high
    assert 0.90 <= hits / 200 <= 0.99, hits


def test_per_episode_weighting_is_the_episode_mean():
    """Targets with 1 and 3 episodes: the per-episode statistic is the plain episode mean (targets
    weighted by their episode count), the per-target one the mean of target means; a resample that
    draws the same target every time gives that target's own mean, so the interval lies within the
    per-target means' range; weights must be positive."""
    a = np.array([1.0, 1.0, 1.0, 0.0])
    b = np.zeros(4)
    targets = np.array([5, 9, 9, 9])  # target 5: difference 1; target 9: 2/3
    episode = paired_difference(a, b, targets, per_episode=True, resamples=500)
    target = paired_difference(a, b, targets, resamples=500)
    assert episode["mean"] == pytest.approx(0.75) and target["mean"] == pytest.approx((1 + 2 / 3) / 2)
    assert 2 / 3 - 1e-12 <= episode["ci95"][0] <= episode["ci95"][1] <= 1 + 1e-12
    with pytest.raises(Exception):
        bootstrap_mean_ci(np.array([0.1, 0.2]), weights=np.array([1.0, 0.0]))


def test_per_target_means_and_pooling_over_seeds():
    """Episodes average per target; pooling averages each common target over seeds and drops
    targets missing from a seed."""
    unique, means = per_target_means(np.array([1.0, 0.0, 1.0, 1.0]), np.array([7, 7, 3, 3]))
    assert unique.tolist() == [3, 7] and means.tolist() == [1.0, 0.5]
    pooled = pooled_difference([{"target_index": [1, 2, 3], "difference": [0.2, 0.4, 0.0]},
                                {"target_index": [2, 3, 4], "difference": [0.0, 0.2, 9.0]}], resamples=200)
    assert pooled["mean"] == pytest.approx(np.mean([0.2, 0.1])) and pooled["target_count"] == 2
    assert pooled["per_seed_mean"] == pytest.approx([0.2, 0.1])
    with pytest.raises(Exception):
        bootstrap_mean_ci(np.array([0.1]))


def test_per_target_balanced_accuracy_by_hand():
    """K = 2: subsets {0}, {1}, {0,1}; a target right on {0} and {0,1} only scores
    (1/2 + 1) / 2 = 0.75 (mean over sizes of the accuracy within each size)."""
    probs = np.full((1, 4, 2), np.nan, np.float32)
    probs[0, 1], probs[0, 2], probs[0, 3] = [0.9, 0.1], [0.2, 0.8], [0.6, 0.4]
    assert per_target_balanced_accuracy({"subset_probs": probs, "classes": np.array([0])}).tolist() == [0.75]


def test_unmasked_random_draws_with_repeats():
    """RAND with repeats: the distinct slots never exceed the flights, start at slot 0, and over
    many episodes some flights repeat a slot (the expected distinct count is below the flights)."""
    data = random_table(50, seed=2)
    targets, rotations = all_episodes(data)
    policy = UnmaskedRandomPolicy(data)
    chosen = policy.select_views(targets, rotations, np.random.default_rng(0))
    assert (chosen.counts <= policy.flown_counts).all() and (chosen.slots[:, 0] == 0).all()
    for row, count in zip(chosen.slots, chosen.counts):
        assert len(set(row[:count].tolist())) == count and (row[count:] == -1).all()
    assert chosen.counts.mean() < policy.flown_counts.mean() - 0.3


def test_best_fixed_order_and_confidence_stop():
    """Only view 3 is informative: the best order takes slot 3 second; threshold 0 stops after one
    view, a threshold above 1 never stops early; the threshold found for 2 views gives 2."""
    data = informative_table(40, seed=3)
    targets, rotations = all_episodes(data, all_rotations=False)
    order = best_fixed_order(data, SumStub(), targets, rotations)[0]
    assert order[0] == 0 and order[1] == 3 and sorted(order) == list(range(K))
    counts = {t: ConfidenceStopPolicy(data, SumStub(), order, threshold=t).select_views(targets, rotations).counts
              for t in (0.0, 1.1)}
    assert (counts[0.0] == 1).all() and (counts[1.1] == K).all()
    threshold, views = threshold_for_views(data, SumStub(), order, targets, rotations, 2.0)
    assert views == pytest.approx(2.0, abs=0.1)


def _pose_table(target_count, seed):
    """The informative view is the one at aspect 90 deg: slot 1 for half the targets, slot 2 for
    the others, and aspect_deg says which."""
    rng = np.random.default_rng(seed)
    classes = rng.integers(0, 2, target_count)
    features = np.zeros((target_count, K, 4), np.float32)
    features[:, :, 0] = rng.uniform(-0.1, 0.1, (target_count, K))
    informative = np.where(np.arange(target_count) % 2 == 0, 1, 2)
    features[np.arange(target_count), informative, 0] = np.where(classes == 1, 1.0, -1.0)
    first_aspect = np.where(informative == 1, 30.0, 330.0)
    aspect = np.mod(first_aspect[:, None] + 60.0 * np.arange(K)[None, :], 360.0)
    return FeatureSet(features, ring_angles(target_count), classes), aspect


def test_pose_aware_chooser_uses_the_aspect_and_beats_one_fixed_order():
    """Fitted per aspect bin on one table, the pose-aware chooser takes the informative view on
    another at two views and is always right there; one fixed order is right about 75% of the time."""
    fit, fit_aspect = _pose_table(40, seed=0)
    test, test_aspect = _pose_table(40, seed=1)
    fit_targets, fit_rotations = all_episodes(fit, all_rotations=False)
    groups = aspect_bins_of_episodes(fit_aspect, fit_targets, fit_rotations, 12)
    orders = best_fixed_order(fit, SumStub(), fit_targets, fit_rotations, groups=groups, group_count=12)

    class TwoViews:
        def select_views(self, targets, rotations, rng=None):
            from learn.rl.view_policies import ViewSequences
            return ViewSequences(np.zeros((len(targets), K), np.int64), np.full(len(targets), 2))

    targets, rotations = all_episodes(test, all_rotations=False)
    pose = PoseAwarePolicy(test, test_aspect, orders, TwoViews()).select_views(targets, rotations)
    informative = np.where(np.arange(40) % 2 == 0, 1, 2)
    assert (pose.slots[:, 1] == informative).all()
    fixed = ConfidenceStopPolicy(test, SumStub(), best_fixed_order(fit, SumStub(), fit_targets, fit_rotations)[0],
                                 count_policy=TwoViews()).select_views(targets, rotations)
    assert (fixed.slots[:, 1] == informative).mean() == pytest.approx(0.5)


@pytest.fixture(scope="module")
def seed_runs(tmp_path_factory):
    """Two seed folders as the pipeline leaves them, from a tiny classifier and random V-QF."""
    root = tmp_path_factory.mktemp("summary")
    for seed in (0, 1):
        folder = root / "run" / f"seed{seed}"
        (folder / "classifiers").mkdir(parents=True)
        (folder / "features").mkdir()
        save_checkpoint(tiny_classifier(seed=seed), folder / "classifiers" / "gmvatr-avg.pt",
                        provenance={"commit": "test"}, dtype="float32")
        sha = json.loads((folder / "classifiers" / "gmvatr-avg.json").read_text())["weights_sha256"]
        tables = {}
        for split, table_seed in (("val", 1), ("test", 2), ("train-policy", 3)):
            data = random_table(6, seed=table_seed)
            path = folder / "features" / f"gmvatr-avg.{split}-features.npz"
            write_feature_table(path, data, split, sha)
            tables[split] = (path, data)
        test_path, test_data = tables["test"]
        rng = np.random.default_rng(seed)
        for name in ("gmvatr-avg", "gmvatr"):  # rewrite the test tables with subset predictions
            table = dict(np.load(test_path))
            table["target_index"] = np.arange(100, 106)
            table["subset_probs"] = rng.dirichlet(np.ones(5), size=(6, 1 << K)).astype(np.float16)
            np.savez_compressed(folder / "features" / f"{name}.test-features.npz", **table)
        save_policy_checkpoint(random_network(seed=seed), folder / "policies" / "vqf-gmvatr-avg.pt", provenance={
            "classifier": {"path": "../classifiers/gmvatr-avg.pt", "weights_sha256": sha, "model_kind": "gmvatr-avg"},
            "leakage": {"policy_train_vs_test_gap": 0.004 * (1 - 2 * seed), "tolerance": 0.01,
                        "within_tolerance": True}})
        metrics = {str(v): {"accuracy": 0.6 + 0.05 * v + 0.01 * seed, "macro_recall": 0.5} for v in range(1, K + 1)}
        (folder / "gmvatr-avg.test.json").write_text(json.dumps({"metrics": metrics}))
    return root / "run"


def test_compare_and_summary_end_to_end(seed_runs, capsys):
    """compare writes every policy (the oracle marked as knowing the label) and the paired
    differences; summary pools both seeds: its means are the seed means of the paired files."""
    for seed in (0, 1):
        folder = seed_runs / f"seed{seed}"
        features = folder / "features"
        assert main(["compare", "--policy", str(folder / "policies" / "vqf-gmvatr-avg.pt"),
                     "--features-val", str(features / "gmvatr-avg.val-features.npz"),
                     "--features-test", str(features / "gmvatr-avg.test-features.npz"),
                     "--no-avg-features-test", str(features / "gmvatr.test-features.npz"),
                     "--json", str(folder / "paired-gmvatr-avg.json"), "--resamples", "200",
                     "--device", "cpu", "--seed", str(seed)]) == 0
    assert "vqf_minus_rand2" in capsys.readouterr().out
    paired = [json.loads((seed_runs / f"seed{s}" / "paired-gmvatr-avg.json").read_text()) for s in (0, 1)]
    assert paired[0]["metrics"]["oracle"]["knows"].startswith("label")
    for p in paired:
        assert set(p["metrics"]) >= {"v-qf", "rand2", "rand2-unmasked", "rand1-unmasked", "confidence-fixed-order",
                                     "fixed-order", "oracle"}
        assert p["choices"]["split"] == "val"
        assert p["metrics"]["rand2"]["average_views"] == pytest.approx(p["metrics"]["v-qf"]["average_views"])
        assert all(m["accuracy"] <= p["metrics"]["oracle"]["accuracy"] for m in p["metrics"].values())
    out = seed_runs.parent / "results" / "summary.json"
    assert main(["summary", "--runs", str(seed_runs), "--out", str(out), "--resamples", "200"]) == 0
    summary = json.loads(out.read_text())
    assert summary["training_seeds"] == [0, 1]
    for key in ("vqf_minus_rand2", "vqf_minus_fixed_offset", "avg_minus_no_avg"):
        assert set(summary[key]) >= {"mean", "ci95"} and summary[key]["ci95"][0] <= summary[key]["mean"] <= \
            summary[key]["ci95"][1]
    expected = np.mean([p["comparisons"]["vqf_minus_rand2"]["mean"] for p in paired])
    assert summary["vqf_minus_rand2"]["mean"] == pytest.approx(expected)
    assert summary["vqf_accuracy"]["mean"] == pytest.approx(np.mean([p["metrics"]["v-qf"]["accuracy"] for p in paired]))
    assert summary["single_view_accuracy"]["values"] == pytest.approx([0.65, 0.66])
    assert summary["six_view_accuracy"]["mean"] == pytest.approx(0.905)
    assert summary["policy_train_vs_test_gap"]["max_abs"] == pytest.approx(0.004)
    assert summary["table1"]["gmvatr-avg"]["accuracy"]["6"]["sd"] == pytest.approx(0.005)
    assert math.isfinite(summary["vqf_average_views"]["mean"])


def test_summary_arms_repeat_the_keys_of_each_arm(seed_runs, tmp_path):
    """``summary --arm NAME=DIR``: ``arms`` holds, per arm, the keys the top level has, computed from
    that arm's folders alone (here the default arm pools seeds 0 and 1, the other arm is seed 1)."""
    from learn.analysis.summary import ARM_KEYS

    for seed in (0, 1):
        folder = seed_runs / f"seed{seed}"
        features = folder / "features"
        if not (folder / "paired-gmvatr-avg.json").is_file():
            assert main(["compare", "--policy", str(folder / "policies" / "vqf-gmvatr-avg.pt"),
                         "--features-val", str(features / "gmvatr-avg.val-features.npz"),
                         "--features-test", str(features / "gmvatr-avg.test-features.npz"),
                         "--json", str(folder / "paired-gmvatr-avg.json"), "--resamples", "200",
                         "--device", "cpu", "--seed", str(seed)]) == 0
    out = tmp_path / "summary.json"
    assert main(["summary", "--runs", str(seed_runs), "--arm", f"resting={seed_runs}", "--arm",
                 f"authors={seed_runs / 'seed1'}", "--out", str(out), "--resamples", "200"]) == 0
    summary = json.loads(out.read_text())
    assert set(summary["arms"]) == {"resting", "authors"}
    resting, authors = summary["arms"]["resting"], summary["arms"]["authors"]
    for key in ("training_seeds", "vqf_minus_rand2", "vqf_minus_fixed_offset", "vqf_accuracy", "vqf_average_views",
                "single_view_accuracy", "six_view_accuracy", "policy_train_vs_test_gap"):
        assert key in ARM_KEYS and resting[key] == summary[key] and key in authors
    assert authors["training_seeds"] == [1]
    paired = json.loads((seed_runs / "seed1" / "paired-gmvatr-avg.json").read_text())
    assert authors["vqf_minus_rand2"]["mean"] == pytest.approx(paired["comparisons"]["vqf_minus_rand2"]["mean"])
    assert authors["single_view_accuracy"]["values"] == pytest.approx([0.66])
    assert main(["summary", "--runs", str(seed_runs), "--arm", "authors", "--out", str(out)]) == 2


def test_summary_user_errors_exit_2_with_one_line(tmp_path, capsys):
    """No seed folders, or a seed folder without its comparison: one error line, status 2, no file."""
    (tmp_path / "seed0").mkdir()
    for runs in ([str(tmp_path / "nothing")], [str(tmp_path)]):
        assert main(["summary", "--runs", *runs, "--out", str(tmp_path / "s.json")]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ")
    assert not (tmp_path / "s.json").exists()


def test_select_policy_keeps_the_best_validation_return(tmp_path, capsys):
    """Of three candidates, the one with the highest val return is copied (weights, sidecar and
    training log), loads and verifies under its new name, and its sidecar lists every candidate."""
    from learn.rl.policy_checkpoint import load_policy_checkpoint

    for name, value in (("a", 1.0), ("b", 3.0), ("c", 3.0)):
        save_policy_checkpoint(random_network(seed=len(name) + ord(name)), tmp_path / f"vqf.{name}.pt", provenance={
            "classifier": {"weights_sha256": "x"}, "val_metrics": {"mean_reward": value}})
        (tmp_path / f"vqf.{name}.train-log.csv").write_text(f"step,val_return\n100,{value}\n")
    assert main(["select-policy", "--candidates", *(str(tmp_path / f"vqf.{n}.pt") for n in "abc"),
                 "--out", str(tmp_path / "vqf.pt")]) == 0
    loaded = load_policy_checkpoint(tmp_path / "vqf.pt")
    assert loaded.sidecar["selection"]["selected"] == "vqf.b.pt"
    assert loaded.sidecar["selection"]["candidates"] == {"vqf.a.pt": 1.0, "vqf.b.pt": 3.0, "vqf.c.pt": 3.0}
    assert (tmp_path / "vqf.pt").read_bytes() == (tmp_path / "vqf.b.pt").read_bytes()
    assert (tmp_path / "vqf.train-log.csv").read_text() == "step,val_return\n100,3.0\n"


def test_view_gcn_can_fly_its_own_vqf():
    """The survey tables' View-GCN row can use its own V-QF (policies/vqf-view-gcn.pt)."""
    from planning.evaluation.tables import paper_methods

    row = next(m for m in paper_methods(view_gcn_policy="own-vqf") if m.key == "view-gcn")
    assert row.policy == "vqf-view-gcn" and row.policy_kinds == ("view-gcn",)
    assert next(m for m in paper_methods() if m.key == "view-gcn").policy == "vqf-gmvatr-avg"
    with pytest.raises(Exception):
        paper_methods(view_gcn_policy="own")
