"""The headroom report's arithmetic on synthetic tables whose answers are known."""

import numpy as np
import pytest

from learn.analysis.headroom import ASPECT_BINS, headroom_from_predictions
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)


def synthetic(target_count=240, view_count=6, seed=0):
    """Every first view is wrong; the right second view is offset 1 when the first view's feature 0
    is positive, offset 3 otherwise; other features are noise."""
    rng = np.random.default_rng(seed)
    sign = rng.choice([-1.0, 1.0], size=(target_count, view_count))
    features = np.concatenate([sign[..., None], rng.normal(size=(target_count, view_count, 7))], axis=-1)
    correct2 = np.zeros((target_count, view_count, view_count), dtype=bool)
    for n in range(target_count):
        for i in range(view_count):
            correct2[n, i, (i + (1 if sign[n, i] > 0 else 3)) % view_count] = True
    correct1 = np.zeros((target_count, view_count), dtype=bool)
    correct_all = np.arange(target_count) % 4 != 0  # 0.75
    return correct1, correct2, correct_all, features, rng.integers(0, 5, size=target_count), sign


def test_known_answers():
    """random = 1/(K-1), best fixed offset = the larger of the two offsets' shares, probe = oracle = 1."""
    correct1, correct2, correct_all, features, classes, sign = synthetic()
    result = headroom_from_predictions(correct1, correct2, correct_all, features, classes)
    assert result["first_view_wrong_episodes"] == correct1.size
    assert result["single_view_accuracy"] == 0.0 and result["six_view_accuracy"] == 0.75
    assert result["random"] == pytest.approx(1 / 5)
    share_positive = (sign > 0).mean()
    assert result["best_fixed_offset"] == pytest.approx(max(share_positive, 1 - share_positive))
    assert result["best_fixed_offset_deg"] == (60.0 if share_positive > 0.5 else 180.0)
    assert result["per_offset"]["60"] == pytest.approx(share_positive)
    assert result["per_offset"]["120"] == 0.0
    assert result["oracle"] == 1.0
    assert result["probe"] >= 0.98


def test_only_wrong_first_views_count_and_noise_features_do_not_help():
    """Episodes whose first view is right are left out; with features unrelated to the answer the
    cross-validated probe is no better than the best fixed offset (it cannot see the test fold)."""
    correct1, correct2, correct_all, features, classes, sign = synthetic(seed=1)
    correct1[: len(correct1) // 2] = True
    noise = np.random.default_rng(5).normal(size=features.shape)
    result = headroom_from_predictions(correct1, correct2, correct_all, noise, classes)
    assert result["first_view_wrong_episodes"] == correct1.size // 2
    assert result["single_view_accuracy"] == 0.5
    assert result["probe"] <= result["best_fixed_offset"] + 0.05
    assert result["probe"] < 0.7


def test_paired_intervals_match_the_headline_and_cover_only_real_gaps():
    """The paired differences equal the headline differences (every target has the same number of
    episodes, so the per-target mean is the episode mean); the informative probe's interval over
    random lies well above 0, the noise probe's interval over the best fixed offset contains 0, and
    the oracle's constant gain (every episode has exactly one right offset) has a zero-width interval."""
    correct1, correct2, correct_all, features, classes, _ = synthetic(seed=3)
    result = headroom_from_predictions(correct1, correct2, correct_all, features, classes)
    paired = result["paired"]
    for a, b in (("probe", "random"), ("probe", "best_fixed_offset"), ("oracle", "random")):
        item = paired[f"{a}_minus_{b}"]
        assert item["mean"] == pytest.approx(result[a] - result[b])
        assert item["ci95"][0] <= item["mean"] <= item["ci95"][1]
        assert item["target_count"] == len(classes)
    assert paired["probe_minus_random"]["ci95"][0] > 0.7
    correct1[::3, 0] = True  # unequal episode counts per target: the paired mean is still the episode mean
    uneven = headroom_from_predictions(correct1, correct2, correct_all, features, classes)
    for a, b in (("probe", "random"), ("oracle", "random")):
        item = uneven["paired"][f"{a}_minus_{b}"]
        assert item["mean"] == pytest.approx(uneven[a] - uneven[b])
        assert item["ci95"][0] <= item["mean"] <= item["ci95"][1]
    correct1[::3, 0] = False
    noise = np.random.default_rng(6).normal(size=features.shape)
    blind = headroom_from_predictions(correct1, correct2, correct_all, noise, classes)["paired"]
    low, high = blind["probe_minus_best_fixed_offset"]["ci95"]
    assert low < 0.0 < high
    assert paired["oracle_minus_random"]["ci95"] == pytest.approx([0.8, 0.8])


def test_pose_aware_chooser_reads_the_aspect_and_nothing_else():
    """Where the right offset follows the first view's aspect (offset 1 below 180 deg, 3 above), the
    cross-validated pose-aware chooser finds it and its interval over the cross-validated best fixed
    offset lies far above 0; where the aspect is unrelated to the answer it gains nothing."""
    correct1, correct2, correct_all, features, classes, _ = synthetic(seed=7)
    n, k = correct1.shape
    aspect = np.random.default_rng(8).uniform(0, 360, size=(n, k))
    correct2[:] = False
    for t in range(n):
        for i in range(k):
            correct2[t, i, (i + (1 if aspect[t, i] < 180 else 3)) % k] = True
    noise = np.random.default_rng(9).normal(size=features.shape)
    result = headroom_from_predictions(correct1, correct2, correct_all, noise, classes, aspect_deg=aspect)
    assert result["pose_aware"] == 1.0
    assert result["best_fixed_offset_cv"] <= 0.6
    gain = result["paired"]["pose_aware_minus_best_fixed_offset_cv"]
    assert gain["mean"] == pytest.approx(result["pose_aware"] - result["best_fixed_offset_cv"])
    assert gain["ci95"][0] > 0.3
    unrelated = np.random.default_rng(10).uniform(0, 360, size=(n, k))
    blind = headroom_from_predictions(correct1, correct2, correct_all, noise, classes, aspect_deg=unrelated)
    assert blind["pose_aware"] <= blind["best_fixed_offset_cv"] + 0.05
    assert blind["paired"]["pose_aware_minus_best_fixed_offset_cv"]["ci95"][0] < 0.0
    without = headroom_from_predictions(correct1, correct2, correct_all, noise, classes)
    assert without["pose_aware"] is None and "pose_aware_minus_best_fixed_offset_cv" not in without["paired"]


def test_class_and_pose_bound_finds_structure_the_pose_alone_misses():
    """Where the right offset follows the class (offset 1 for classes 0-1, 3 for the others) and not
    the aspect, the class-and-pose-aware bound finds it and the pose-aware chooser gains nothing."""
    correct1, correct2, correct_all, features, classes, _ = synthetic(seed=11)
    n, k = correct1.shape
    correct2[:] = False
    for t in range(n):
        for i in range(k):
            correct2[t, i, (i + (1 if classes[t] < 2 else 3)) % k] = True
    aspect = np.random.default_rng(12).uniform(0, 360, size=(n, k))
    result = headroom_from_predictions(correct1, correct2, correct_all, features, classes, aspect_deg=aspect)
    assert result["class_pose_aware"] == 1.0
    assert result["pose_aware"] <= result["best_fixed_offset_cv"] + 0.05
    assert result["paired"]["class_pose_aware_minus_best_fixed_offset_cv"]["ci95"][0] > 0.25


def test_lookup_choices_take_each_keys_best_offset_and_fall_back_for_unseen_keys():
    """Targets 0-5 (key 0) are fixed by offset 0, targets 6-8 (key 1) by offset 1, target 9 alone has
    key 2 (offset 2): its fold never saw key 2, so it takes the other folds' best offset overall
    (offset 0, the most common in every fold's complement). With one key for all, every episode
    takes offset 0."""
    from learn.analysis.headroom import lookup_choices
    groups = np.repeat(np.arange(10), 2)
    keys = np.repeat([0] * 6 + [1] * 3 + [2], 2)
    correct = np.zeros((20, 3), dtype=bool)
    correct[np.arange(20), keys] = True
    chosen = lookup_choices(keys, correct, groups, folds=5)
    assert chosen.tolist() == [0] * 12 + [1] * 6 + [0, 0]
    assert np.all(lookup_choices(np.zeros(20), correct, groups, folds=5) == 0)


def test_aspect_table_counts_every_view():
    """The per-class aspect table bins every view once, and its accuracies are the bins' means."""
    correct1, correct2, correct_all, features, classes, _ = synthetic(seed=2)
    correct1 = np.random.default_rng(3).random(correct1.shape) < 0.6
    aspect = np.random.default_rng(4).uniform(-360, 720, size=correct1.shape)
    result = headroom_from_predictions(correct1, correct2, correct_all, features, classes, aspect_deg=aspect,
                                       class_names=["a", "b", "c", "d", "e"])
    table = result["single_view_by_aspect"]["by_class"]
    assert sum(sum(t["count"]) for t in table.values()) == correct1.size
    bins = (np.mod(aspect, 360) // 30).astype(int)
    rows = np.repeat(classes[:, None], correct1.shape[1], axis=1) == 2
    expected = correct1[rows & (bins == 7)].mean()
    assert table["c"]["accuracy"][7] == pytest.approx(expected) and len(table["c"]["count"]) == ASPECT_BINS


def test_cli_refuses_an_unwritable_json_before_work(tmp_path, capsys):
    """A --json under a file (not a folder) exits 2 with one error line, before the checkpoint is read."""
    from learn.cli.main import main

    blocker = tmp_path / "file"
    blocker.write_text("x")
    status = main(["headroom", "--checkpoint", str(tmp_path / "missing.pt"), "--data", str(tmp_path), "--json",
                   str(blocker / "headroom.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and err[0].startswith("error: ") and "missing.pt" not in err[0]


def test_cli_end_to_end_on_a_toy_store(tmp_path, capsys):
    """A two-epoch toy classifier: the JSON holds the required keys, consistent with each other."""
    import json

    from learn.cli.main import main

    store = make_toy_store(tmp_path / "toy.zarr", target_count=30)
    flags = ["--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu", "--no-progress"]
    assert main(["train", "--model", "gmvatr-avg", "--data", str(store), "--out", str(tmp_path / "m.pt"), "--epochs", "1",
                 "--batch-size", "8", "--seed", "1", *flags]) == 0
    out = tmp_path / "results" / "headroom.json"
    assert main(["headroom", "--checkpoint", str(tmp_path / "m.pt"), "--data", str(store), "--split", "val",
                 "--json", str(out), "--device", "cpu", "--no-progress"]) == 0
    result = json.loads(out.read_text())
    for key in ("single_view_accuracy", "six_view_accuracy", "first_view_wrong_episodes", "random",
                "best_fixed_offset", "probe", "oracle", "split"):
        assert key in result, key
    assert result["split"] == "val" and result["target_count"] == 6
    assert result["first_view_wrong_episodes"] == round((1 - result["single_view_accuracy"]) * 36)
    if result["first_view_wrong_episodes"]:
        assert result["random"] <= result["best_fixed_offset"] <= result["oracle"]
        assert result["probe"] <= result["oracle"]
    assert result["commit"]
    # The same report from the classifier's feature table of the split (its float16 features): no store.
    table = tmp_path / "m.val-features.npz"
    assert main(["export-features", "--checkpoint", str(tmp_path / "m.pt"), "--data", str(store), "--split", "val",
                 "--out", str(table), "--device", "cpu", "--no-progress"]) == 0
    from_table = tmp_path / "results" / "headroom-table.json"
    assert main(["headroom", "--checkpoint", str(tmp_path / "m.pt"), "--features", str(table),
                 "--json", str(from_table), "--device", "cpu", "--no-progress"]) == 0
    again = json.loads(from_table.read_text())
    assert again["split"] == "val" and again["target_count"] == 6 and again["features"] == str(table)
    # float16 features may move a prediction near a tie, no more than one episode of the 36
    assert abs(again["single_view_accuracy"] - result["single_view_accuracy"]) <= 1 / 36 + 1e-9
    assert abs(again["first_view_wrong_episodes"] - result["first_view_wrong_episodes"]) <= 1
    capsys.readouterr()
    with pytest.raises(SystemExit) as both:
        main(["headroom", "--checkpoint", str(tmp_path / "m.pt"), "--features", str(table), "--data", str(store),
              "--json", str(from_table)])
    assert both.value.code == 2 and "not allowed with" in capsys.readouterr().err


def test_headroom_table_shows_the_reports_numbers(tmp_path):
    """scripts/headroom_table.py prints each report's accuracies, its paired intervals and the
    per-class accuracy weighted by the aspect table's counts."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "headroom_table.py"
    spec = importlib.util.spec_from_file_location("headroom_table", path)
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    correct1, correct2, correct_all, features, classes, _ = synthetic(seed=4)
    correct1 = np.random.default_rng(7).random(correct1.shape) < 0.5
    aspect = np.random.default_rng(8).uniform(0, 360, size=correct1.shape)
    report = headroom_from_predictions(correct1, correct2, correct_all, features, classes, aspect_deg=aspect,
                                       class_names=["a", "b", "c", "d", "e"])
    report.update(split="val", device="cpu", commit="0" * 40)
    (tmp_path / "r.json").write_text(json.dumps(report))
    out = tmp_path / "t.md"
    assert table.main(["--run", f"toy={tmp_path / 'r.json'}", "--out", str(out)]) == 0
    text = out.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| toy | val"))
    assert f"| {report['probe']:.3f} |" in row and f"| {report['oracle']:.3f} |" in row
    item = report["paired"]["probe_minus_random"]
    assert f"{item['mean']:+.3f} [{item['ci95'][0]:+.3f}, {item['ci95'][1]:+.3f}]" in row
    cv_part, class_part = text.split("Cross-validated choosers")[1].split("Single-view accuracy by class")
    cv_row = next(line for line in cv_part.splitlines() if line.startswith("| toy | "))
    assert f"| {report['best_fixed_offset_cv']:.3f} |" in cv_row and f"| {report['pose_aware']:.3f} |" in cv_row
    item = report["paired"]["pose_aware_minus_best_fixed_offset_cv"]
    assert f"| {item['mean']:+.3f} [{item['ci95'][0]:+.3f}, {item['ci95'][1]:+.3f}] |" in cv_row
    item = report["paired"]["class_pose_aware_minus_best_fixed_offset_cv"]
    assert cv_row.rstrip(" |").endswith(f"{item['mean']:+.3f} [{item['ci95'][0]:+.3f}, {item['ci95'][1]:+.3f}]")
    class_part, modulation_part = class_part.split("How single-view accuracy turns with the aspect")
    class_row = next(line for line in class_part.splitlines() if line.startswith("| toy | "))
    assert f"{correct1[classes == 2].mean():.3f}" == class_row.split("|")[4].strip()
    modulation_row = next(line for line in modulation_part.splitlines() if line.startswith("| toy | "))
    from learn.analysis.headroom import aspect_modulation

    m = aspect_modulation(report["single_view_by_aspect"], 6)
    assert modulation_row.split("|")[1 + 3].strip() == f"{m['c']['range']:.2f} / {m['c']['second_harmonic']:.3f}"
    gains = " | ".join(f"{m['all'][key]:.3f}" for key in ("choice_gain", "null_gain", "half_turn_gain", "half_turn_null_gain"))
    assert modulation_row.rstrip(" |").endswith(gains)


def test_aspect_modulation_of_a_single_good_bin():
    """Accuracy 1 in bin 0 only (12 bins, 6 views 2 bins apart): first views in the other even bins
    have bin 0 among their five others (gain 1 - 1/5), the rest do not (gain 0), so the mean gain
    is 5 x 0.8 / 12 = 1/3; a flat table gains nothing."""
    from learn.analysis.headroom import aspect_modulation

    table = {"by_class": {"spike": {"accuracy": [1.0] + [0.0] * 11, "count": [10] * 12},
                          "flat": {"accuracy": [0.6] * 12, "count": [10] * 12}}}
    result = aspect_modulation(table, 6)
    assert result["spike"]["choice_gain"] == pytest.approx(1 / 3)
    assert result["spike"]["range"] == pytest.approx(1.0)
    assert result["flat"]["choice_gain"] == pytest.approx(0.0)
    assert result["flat"]["first_harmonic"] == pytest.approx(0.0, abs=1e-12)
    assert result["all"]["choice_gain"] == pytest.approx(1 / 6)  # equal counts
    assert result["flat"]["null_gain"] > 0  # ten views a bin: a best of five noisy bins gains by chance


def test_aspect_modulation_null_gain_shrinks_with_the_counts():
    """The noise-alone gain falls like 1 / sqrt(count): 100 times the views a bin, about a tenth."""
    from learn.analysis.headroom import aspect_modulation

    def null(count):
        table = {"by_class": {"c": {"accuracy": [0.5] * 12, "count": [count] * 12}}}
        return aspect_modulation(table, 6, null_draws=400)["c"]["null_gain"]

    ratio = null(40) / null(4000)
    assert 8 < ratio < 12.5


def test_aspect_modulation_of_a_mirror_symmetric_target():
    """Accuracy m + A cos(2 aspect), a shape symmetric under 180 deg: the second harmonic is A, the
    first 0; of the five other views (60 deg apart) the mirror repeats the first view's accuracy,
    and the best minus the mean matches a direct computation. A class with an empty bin, or views
    that do not divide the bins, gets None."""
    from learn.analysis.headroom import aspect_modulation

    centres = np.deg2rad(np.arange(12) * 30.0 + 15.0)
    accuracy = 0.5 + 0.2 * np.cos(2 * centres)
    table = {"by_class": {"c": {"accuracy": list(accuracy), "count": [5] * 12},
                          "gap": {"accuracy": [None] + [0.5] * 11, "count": [0] + [5] * 11}}}
    result = aspect_modulation(table, 6)
    assert result["c"]["second_harmonic"] == pytest.approx(0.2)
    assert result["c"]["first_harmonic"] == pytest.approx(0.0, abs=1e-12)
    others = np.array([[accuracy[(b + 2 * j) % 12] for j in range(1, 6)] for b in range(12)])
    assert result["c"]["choice_gain"] == pytest.approx(float(np.mean(others.max(axis=1) - others.mean(axis=1))))
    assert result["gap"] is None
    assert aspect_modulation(table, 5)["c"] is None


def test_half_turn_headings_find_a_broadside_glint_more_often():
    """A shape right 0.9 of the time broadside (bins 0 and 6, both sides) and 0.3 otherwise.
    Headings 60 deg apart reach a broadside bin from the even first bins only: from 0 and 6 the
    other broadside is among the others once (gain 0.9 - 0.42), from 2, 4, 8 and 10 both are
    (0.9 - 0.54), so the mean gain is (2 x 0.48 + 4 x 0.36) / 12 = 0.2. Headings 30 deg apart reach
    one broadside bin from every first bin but the broadside ones themselves: 10 x 0.48 / 12 = 0.4."""
    from learn.analysis.headroom import aspect_modulation

    accuracy = [0.9 if b in (0, 6) else 0.3 for b in range(12)]
    result = aspect_modulation({"by_class": {"c": {"accuracy": accuracy, "count": [5] * 12}}}, 6)["c"]
    assert result["choice_gain"] == pytest.approx(0.2)
    assert result["half_turn_gain"] == pytest.approx(0.4)
    assert aspect_modulation({"by_class": {"c": {"accuracy": [0.5] * 6, "count": [5] * 6}}}, 6)["c"]["half_turn_gain"] is None


def test_choice_gain_matches_episodes_counted_one_by_one():
    """An asymmetric table with unequal counts: the gain equals a plain loop over first views i
    (each of the K alike), first-view bins b (by count) and the other views j at b + (j - i) steps,
    for headings over a whole turn (2 bins a step) and over half a turn (1 bin a step)."""
    from learn.analysis.headroom import aspect_modulation

    rng = np.random.default_rng(3)
    accuracy, count = rng.random(12), rng.integers(1, 20, 12)
    result = aspect_modulation({"by_class": {"c": {"accuracy": list(accuracy), "count": list(count)}}}, 6)["c"]
    for key, step in (("choice_gain", 2), ("half_turn_gain", 1)):
        total = 0.0
        for i in range(6):
            for b in range(12):
                values = [accuracy[(b + (j - i) * step) % 12] for j in range(6) if j != i]
                total += count[b] * (max(values) - np.mean(values))
        assert result[key] == pytest.approx(total / (6 * count.sum()))


def test_headroom_table_spread_over_seeds(tmp_path):
    """--spread gives the mean and the population SD of the named runs' numbers: two reports whose
    single-view accuracies are 0.6 and 0.8 read 0.700 +- 0.100; an unknown run name is an error."""
    import importlib.util
    import json
    from pathlib import Path

    import pytest

    path = Path(__file__).resolve().parents[1] / "scripts" / "headroom_table.py"
    spec = importlib.util.spec_from_file_location("headroom_table", path)
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    correct1, correct2, correct_all, features, classes, _ = synthetic(seed=4)
    aspect = np.random.default_rng(8).uniform(0, 360, size=correct1.shape)
    report = headroom_from_predictions(correct1, correct2, correct_all, features, classes, aspect_deg=aspect,
                                       class_names=["a", "b", "c", "d", "e"])
    args = []
    for name, accuracy in (("s0", 0.6), ("s1", 0.8)):
        (tmp_path / f"{name}.json").write_text(json.dumps({**report, "single_view_accuracy": accuracy}))
        args += ["--run", f"{name}={tmp_path / f'{name}.json'}"]
    out = tmp_path / "t.md"
    assert table.main(args + ["--spread", "both=s0|s1", "--out", str(out)]) == 0
    row = next(line for line in out.read_text().splitlines() if line.startswith("| both | 2 |"))
    assert row.split("|")[3].strip() == "0.700 +- 0.100"
    oracle = report["paired"]["oracle_minus_random"]["mean"]
    assert row.split("|")[5].strip() == f"{oracle:+.3f} +- 0.000"
    with pytest.raises(SystemExit, match="no --run named 's2'"):
        table.main(args + ["--spread", "bad=s0|s2", "--out", str(tmp_path / "u.md")])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_reports_best_label_free_chooser_is_at_least_each_chooser_it_lists(seed):
    """``best_label_free`` is the best of the label-free choosers listed, named, and called a lower
    bound; on features whose cue is not linear (the right offset follows |feature 0| > 1) the kNN
    reads it and the best label-free chooser is at least as good as the kNN."""
    from learn.analysis.headroom import LABEL_FREE_CHOOSERS

    rng = np.random.default_rng(seed)
    n, k = 240, 6
    x = rng.normal(size=(n, k, 1)) * 1.5
    features = np.concatenate([x, rng.normal(size=(n, k, 3))], axis=-1)
    correct2 = np.zeros((n, k, k), dtype=bool)
    for t in range(n):
        for i in range(k):
            correct2[t, i, (i + (1 if abs(x[t, i, 0]) > 1 else 3)) % k] = True
    correct1 = np.zeros((n, k), dtype=bool)
    posterior = rng.dirichlet(np.ones(5), (n, k))
    result = headroom_from_predictions(correct1, correct2, np.ones(n, bool), features, rng.integers(0, 5, n),
                                       posterior=posterior)
    assert result["best_label_free_chooser"] in LABEL_FREE_CHOOSERS
    for name in LABEL_FREE_CHOOSERS:
        assert result["best_label_free"] >= result[name], name
    assert result["best_label_free"] == result[result["best_label_free_chooser"]]
    assert "lower bound" in result["best_label_free_is"]
    assert result["knn"] > result["best_fixed_offset_cv"] + 0.1
    assert result["paired"]["best_label_free_minus_random"]["mean"] == pytest.approx(
        result["best_label_free"] - result["random"])


def test_class_pose_reports_its_episodes_per_key_and_says_when_too_few():
    """The class-and-pose record gives the training episodes per key; with 60 targets over 60 keys
    it says the figure cannot be read, with 2400 targets it does not."""
    for n, enough in ((60, False), (2400, True)):
        correct1, correct2, correct_all, features, classes, _ = synthetic(target_count=n, seed=13)
        aspect = np.random.default_rng(14).uniform(0, 360, size=correct1.shape)
        result = headroom_from_predictions(correct1, correct2, correct_all, features, classes, aspect_deg=aspect)
        record = result["class_pose"]
        assert record["enough_episodes"] is enough and ("note" in record) is not enough
        # episodes per key: about 4/5 of the n K / (5 classes x 12 bins) episodes of a key train each fold
        assert record["training_episodes_per_key"]["median"] == pytest.approx(0.8 * n * 6 / 60, rel=0.35)
