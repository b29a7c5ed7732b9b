"""The diagnostic (``learn diagnose``): redraws that keep the scene, the statistics on synthetic
correctness arrays whose answers are known, the label-free choosers' inputs, and the command."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from learn.analysis.choosers import LabelFreeInputs, cross_validate, make_scorer, target_folds
from learn.analysis.diagnostic import diagnostic_statistics, episodes_of, heading_oracle_outcome, variance_shares, vqf_ceiling
from sonarsim.core.errors import ConfigError

SMALL_STORE_TARGETS = 12


@pytest.fixture(scope="module")
def small_store(tmp_path_factory, cpu_kernels) -> Path:
    """A real store (cheap rays) of 12 targets x 6 views, rendered on the CPU."""
    from sonarsim.physics.config import SonarConfig
    from sonarsim import DatasetConfig, generate_dataset

    path = tmp_path_factory.mktemp("diagnose") / "store"
    config = DatasetConfig(target_count=SMALL_STORE_TARGETS, seed=5, sonar=DatasetConfig().sonar.replace(
        rays_per_bin=1, along_track_rays=1))
    assert isinstance(config.sonar, SonarConfig)
    generate_dataset(config, path, device="cpu", batch_targets=6)
    return path


def _store_config(path: Path):
    import zarr

    from sonarsim import DatasetConfig

    group = zarr.open_group(str(path), mode="r")
    return group, DatasetConfig.from_dict(dict(group.attrs["config"]))


def test_redraws_keep_the_scene_and_redraw_only_the_speckle_and_motion(small_store):
    """Every draw of a target has the store's scene, headings and noise levels; the speckle seeds
    differ between draws and draw 0's are the store's; draw 0 renders the store's views byte for
    byte and a later draw renders different views of the same scene."""
    from sonarsim.dataset import draw_target, metadata_arrays, redraw_target, render_redraws
    from sonarsim.oid.render import SideScanRenderer

    group, config = _store_config(small_store)
    stored_seeds = np.asarray(group["speckle_seed"][:])
    for n in range(SMALL_STORE_TARGETS):
        stored = draw_target(config, n)
        draws = [redraw_target(config, n, d) for d in range(4)]
        assert all(d.scene == stored.scene for d in draws)
        assert all(np.array_equal(d.thetas_deg, stored.thetas_deg) for d in draws)
        assert np.array_equal(draws[0].speckle_seeds, stored_seeds[n])
        seeds = np.stack([d.speckle_seeds for d in draws]).reshape(-1)
        assert len(set(seeds.tolist())) == seeds.size  # no two (draw, view) share a seed
    redrawn = metadata_arrays(config, [redraw_target(config, n, 3) for n in range(SMALL_STORE_TARGETS)])
    for name in ("classes", "yaw_deg", "tilt_deg", "burial_m", "dims_m", "mu_target", "mu_seabed", "terrain_seed",
                 "texture_seed", "shape_seed", "thetas_deg"):
        assert np.array_equal(redrawn[name], np.asarray(group[name][:]), equal_nan=True), name
    renderer = SideScanRenderer(config.sonar, device="cpu")
    targets = [4, 1]
    (images,) = list(render_redraws(renderer, config, [targets], 3))
    stored_images = np.stack([np.asarray(group["images"][n]) for n in targets]).astype(np.float32)
    assert images.shape == (2, 3, config.view_count, *config.image_shape)
    assert np.array_equal(images[:, 0], stored_images)
    for d in (1, 2):
        assert not np.any([np.array_equal(images[t, d, k], images[t, 0, k]) for t in range(2) for k in range(6)])
    # the same scene: the mean intensity of a view moves little between draws next to its spread over headings
    mean = images.mean(axis=(-1, -2))  # [T, D, K]
    assert np.abs(mean - mean.mean(axis=1, keepdims=True)).mean() < np.abs(mean - mean.mean()).mean()


def test_redraws_on_a_host_pool_change_no_byte(small_store):
    """The redraws' host work on worker processes (``render_redraws(host=)``: the draws in pieces,
    the meshes and pass geometry through ``prepared_jobs``) renders what the producer thread does."""
    from sonarsim.dataset import draw_target, metadata_arrays, render_redraws
    from sonarsim.dataset.hostpool import HostPool, MIN_PIECE_SCENES
    from sonarsim.oid.render import SideScanRenderer

    _, config = _store_config(small_store)
    renderer = SideScanRenderer(config.sonar, device="cpu")
    many = list(range(2 * MIN_PIECE_SCENES + 5))  # drawn in pieces (the indices of a larger store)
    wide = dataclasses.replace(config, target_count=len(many))
    with HostPool(2) as pool:
        pieces, whole = pool.draws(wide, many), [draw_target(wide, n) for n in many]
        assert [d.scene for d in pieces] == [d.scene for d in whole]
        for name, values in metadata_arrays(wide, whole).items():
            assert np.array_equal(metadata_arrays(wide, pieces)[name], values, equal_nan=True), name
        pooled = [images.copy() for images in render_redraws(renderer, config, [[4, 1], [0]], 2, host=pool)]
    alone = [images.copy() for images in render_redraws(renderer, config, [[4, 1], [0]], 2)]
    assert len(pooled) == len(alone) == 2
    assert all(a.tobytes() == b.tobytes() for a, b in zip(pooled, alone))


def test_a_negative_draw_is_refused():
    """A draw index below 0 is a ConfigError naming the draw."""
    from sonarsim.dataset import redraw_seed
    with pytest.raises(ConfigError, match="draw"):
        redraw_seed(0, 1, 2, -1)


def _planted(rng, n, k, d, sd_target, sd_heading, sd_draw):
    return (rng.normal(0, sd_target, (n, 1, 1)) + rng.normal(0, sd_heading, (n, k, 1))
            + rng.normal(0, sd_draw, (n, k, d)))


@pytest.mark.parametrize("sds", [pytest.param((1.0, 1.0, 1.0), id="equal"),
                                 pytest.param((0.5, 1.0, 1.5), id="draws-dominate"),
                                 pytest.param((1.5, 0.7, 0.4), id="targets-dominate")])
def test_variance_split_recovers_planted_components(sds):
    """A nested c = target + heading + draw effect with known variances gives back their shares."""
    rng = np.random.default_rng(1)
    c = _planted(rng, 3000, 6, 4, *sds)
    shares = variance_shares(c)
    planted = np.square(sds) / np.square(sds).sum()
    for name, expected in zip(("targets", "headings", "draws"), planted):
        assert shares[name] == pytest.approx(expected, abs=0.02), name


def test_variance_split_of_binary_correctness_from_planted_probabilities():
    """Bernoulli c with per-(target, heading) probabilities: the draw share is E[p(1-p)] / Var(c)
    and a target-only structure leaves no heading share."""
    rng = np.random.default_rng(2)
    p = np.broadcast_to(rng.uniform(0.1, 0.9, (4000, 1, 1)), (4000, 6, 1))
    c = rng.random((4000, 6, 4)) < p
    shares = variance_shares(c)
    expected_draws = np.mean(p * (1 - p)) / np.var(c)
    assert shares["draws"] == pytest.approx(expected_draws, abs=0.02)
    assert shares["headings"] < 0.01


def _synthetic(rng, n=300, k=6, d=4, heading_sd=1.5):
    """Correctness with a planted per-(target, heading) accuracy, and pairs right when either view is."""
    latent = _planted(rng, n, k, d, 0.5, heading_sd, 1.0) + 0.3
    c = latent > 0
    pair = c[:, :, None, :] | c[:, None, :, :]
    return c, pair


def test_oracle_gains_are_ordered_and_the_heading_oracle_reads_planted_structure():
    """Per episode the draw oracle is >= the heading oracle >= 0 - ...; with planted heading
    structure the heading oracle gains clearly, and with none (i.i.d. views) its interval covers 0."""
    rng = np.random.default_rng(3)
    c, pair = _synthetic(rng)
    target, first, draw, after = episodes_of(c, pair)
    assert not c[target, first, draw].any() and after.shape == (len(target), 5)
    features = rng.normal(size=(*c.shape, 8))
    posterior = rng.dirichlet(np.ones(5), c.shape)
    classes = rng.integers(0, 5, len(c))
    result = diagnostic_statistics(c, pair, features, posterior, classes, aspect_deg=None, view_count=1.3,
                                   resamples=200)
    assert result["draw_oracle_gain"]["mean"] >= result["heading_oracle_gain"]["mean"] > 0.05
    assert result["heading_oracle_gain"]["ci95"][0] > 0
    assert result["draw_oracle_gain"]["mean"] >= result["heading_pair_oracle_gain"]["mean"] > 0.05
    for chooser in result["label_free_choosers"].values():
        assert chooser["gain"]["mean"] <= result["draw_oracle_gain"]["mean"]
    flat = np.random.default_rng(4).random(c.shape) < 0.6
    flat_pair = flat[:, :, None, :] | flat[:, None, :, :]
    none = diagnostic_statistics(flat, flat_pair, features, posterior, classes, aspect_deg=None, view_count=1.3,
                                 resamples=200)
    low, high = none["heading_oracle_gain"]["ci95"]
    assert low <= 0 <= high
    assert none["variance_shares"]["draws"]["share"] > 0.9


def test_heading_oracle_shares_ties_and_never_beats_the_draw_oracle():
    """Tied scores share the outcome equally; on random tables no episode's heading-oracle outcome
    exceeds the best outcome of its draw."""
    after = np.array([[True, False, False], [False, True, True]])
    score = np.array([[0.5, 0.5, 0.1], [0.2, 0.2, 0.2]])
    assert heading_oracle_outcome(score, after).tolist() == [0.5, pytest.approx(2 / 3)]
    rng = np.random.default_rng(5)
    after = rng.random((500, 5)) < 0.4
    outcome = heading_oracle_outcome(rng.random((500, 5)), after)
    assert np.all(outcome <= after.any(axis=1))


def test_the_ceiling_follows_its_definition():
    """f x min(1, (v - 1) / f) x g: views beyond the first-wrong share buy nothing more."""
    first_wrong = np.full(10, 12.0)  # 12 of 40 episodes per target: f = 0.3
    gain = first_wrong * 0.1  # g = 0.1
    assert vqf_ceiling(first_wrong, gain, 40, 1.27) == pytest.approx(0.3 * 0.9 * 0.1)
    assert vqf_ceiling(first_wrong, gain, 40, 2.0) == pytest.approx(0.03)
    assert vqf_ceiling(first_wrong, gain, 40, 1.0) == 0.0
    assert vqf_ceiling(first_wrong, gain, 40, 1.27, targeted=False) == pytest.approx(0.3 * 0.27 * 0.1)


def test_label_free_inputs_refuse_a_label():
    """A label-free chooser's inputs hold features, posterior and aspect estimate only: a class,
    a correctness or a true pose is refused by name."""
    rng = np.random.default_rng(6)
    features, posterior = rng.normal(size=(20, 4)), rng.dirichlet(np.ones(5), 20)
    for name in ("classes", "correct", "aspect_deg", "label"):
        with pytest.raises(ConfigError, match="refused"):
            LabelFreeInputs.from_arrays(features=features, posterior=posterior, **{name: np.zeros(20)})
    with pytest.raises(ConfigError):
        cross_validate(make_scorer("knn", ("features",)), {"features": features}, np.zeros((20, 5), bool),
                       np.arange(20))


@pytest.mark.parametrize("method", ["fixed", "logistic", "knn"])
def test_a_folds_choices_do_not_depend_on_its_own_outcomes(method):
    """Cross-validated choices of a fold stay the same whatever that fold's outcomes are: no chooser
    is handed the outcomes it is scored on."""
    rng = np.random.default_rng(7)
    groups = np.repeat(np.arange(60), 4)
    inputs = LabelFreeInputs.from_arrays(features=rng.normal(size=(240, 6)), posterior=rng.dirichlet(np.ones(5), 240))
    after = rng.random((240, 5)) < 0.5
    parts = () if method == "fixed" else ("features", "posterior")
    chosen = cross_validate(make_scorer(method, parts), inputs, after, groups, seed=3)
    fold = target_folds(groups, 5, 3)
    changed = after.copy()
    changed[fold == 0] = ~changed[fold == 0]
    again = cross_validate(make_scorer(method, parts), inputs, changed, groups, seed=3)
    assert np.array_equal(chosen[fold == 0], again[fold == 0])
    assert not np.array_equal(chosen[fold != 0], again[fold != 0]) or method == "fixed"


def test_a_label_free_chooser_reads_a_planted_cue():
    """When the first view's features say which offset works, the kNN and logistic choosers find it."""
    rng = np.random.default_rng(8)
    groups = np.repeat(np.arange(200), 4)
    best = rng.integers(0, 5, len(groups))
    after = rng.random((len(groups), 5)) < 0.2
    after[np.arange(len(groups)), best] = True
    features = np.eye(5)[best] + rng.normal(0, 0.3, (len(groups), 5))
    inputs = LabelFreeInputs.from_arrays(features=features, posterior=rng.dirichlet(np.ones(5), len(groups)))
    for method in ("knn", "logistic"):
        chosen = cross_validate(make_scorer(method, ("features",)), inputs, after, groups)
        assert after[np.arange(len(groups)), chosen].mean() > 0.9, method


def test_diagnose_writes_every_key(small_store, tmp_path, capsys, monkeypatch):
    """The command on a tiny store and a one-epoch toy classifier writes all keys, draw 0 equal to
    the store; started again it renders nothing; it refuses a bad --draws with one error line."""
    from learn.cli.main import main

    ckpt = tmp_path / "m.pt"
    flags = ["--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu", "--no-progress"]
    assert main(["train", "--model", "gmvatr-avg", "--data", str(small_store), "--out", str(ckpt), "--epochs", "1",
                 "--batch-size", "4", "--seed", "1", *flags]) == 0
    out = tmp_path / "results" / "diagnostic.json"
    args = ["diagnose", "--checkpoint", str(ckpt), "--data", str(small_store), "--split", "all", "--max-targets", "4",
            "--draws", "2", "--view-count", "1.3", "--resamples", "100", "--device", "cpu", "--no-progress"]
    assert main([*args, "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    for key in ("first_wrong_share", "draw_oracle_gain", "heading_oracle_gain", "class_pose_gain", "class_pose",
                "best_label_free_gain", "best_label_free_chooser", "label_free_choosers", "variance_shares",
                "vqf_minus_rand2_ceiling", "reading", "config", "seeds", "provenance", "draw0_matches_store"):
        assert key in result, key
    assert set(result["variance_shares"]) >= {"draws", "headings", "targets", "method"}
    assert {"commit", "device", "date_utc", "argv"} <= set(result["provenance"])
    assert result["target_count"] == 4 and result["draw_count"] == 2 and result["config"]["view_count"] == 1.3
    assert result["draw0_matches_store"]["identical"] == 4
    with np.load(out.with_name("diagnostic.arrays.npz")) as tables:  # the per-view tables behind the numbers
        assert tables["c"].shape == (4, 6, 2) and tables["pair"].shape == (4, 6, 6, 2)
        assert tables["c"].mean() == pytest.approx(result["single_view_accuracy"])
    assert "lower bound" in result["reading"] and "not a bound on every policy" in result["reading"]
    if result["first_wrong_episodes"]:
        assert result["best_label_free_chooser"] in result["label_free_choosers"]
        best = result["best_label_free_gain"]["mean"]
        assert all(best >= c["gain"]["mean"] for c in result["label_free_choosers"].values())
    # a run started again with the same arguments reuses every finished batch and renders nothing
    import sonarsim.dataset.redraw as redraw

    def no_render(*args, **kwargs):
        raise AssertionError("rendered again")

    monkeypatch.setattr(redraw, "render_redraws", no_render)
    again = tmp_path / "results" / "again.json"
    assert main([*args, "--out", str(again), "--work", str(out.with_name("diagnostic.parts"))]) == 0
    repeated = json.loads(again.read_text())
    for key in ("first_wrong_share", "heading_oracle_gain", "variance_shares", "best_label_free_gain"):
        assert repeated[key] == result[key], key
    with pytest.raises(AssertionError, match="rendered again"):  # the same files, other draws: rendered anew
        main([*args, "--draws", "3", "--out", str(tmp_path / "three.json"), "--work", str(out.with_name("diagnostic.parts"))])
    capsys.readouterr()
    bad = [("1" if previous == "--draws" else a) for previous, a in zip(["", *args], args)]
    assert main([*bad, "--out", str(tmp_path / "bad.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "--draws" in err[0]


def test_diagnose_refuses_a_simulator_that_no_longer_renders_the_store(small_store, tmp_path, monkeypatch, capsys):
    """On the kind of device that made the store, a draw 0 that differs from the stored view (here:
    the speckle seeds changed) is refused with one error line before any result is written."""
    import sonarsim.dataset.redraw as redraw
    from learn.cli.main import main

    ckpt = tmp_path / "m.pt"
    assert main(["train", "--model", "gmvatr-avg", "--data", str(small_store), "--out", str(ckpt), "--epochs", "1",
                 "--batch-size", "4", "--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu",
                 "--no-progress"]) == 0
    monkeypatch.setattr(redraw, "speckle_seed", lambda seed, n, k: 12345 + n + k)
    capsys.readouterr()
    out = tmp_path / "diagnostic.json"
    status = main(["diagnose", "--checkpoint", str(ckpt), "--data", str(small_store), "--split", "all", "--max-targets",
                   "2", "--draws", "2", "--view-count", "1.3", "--device", "cpu", "--no-progress", "--out", str(out)])
    assert status == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "renders differently" in err[0]


def test_the_predicted_class_and_aspect_table_reads_a_planted_cue():
    """Where the right offset follows the predicted class and the aspect (mod 180) the first view
    shows, the label-free table finds it; with the cue scrambled it does no better than chance."""
    rng = np.random.default_rng(9)
    e = 1500
    groups = np.repeat(np.arange(e // 3), 3)
    predicted = rng.integers(0, 3, e)
    aspect_bin = rng.integers(0, 6, e)
    best = (predicted + aspect_bin) % 5
    after = rng.random((e, 5)) < 0.2
    after[np.arange(e), best] = True
    two_a = np.radians(2 * (aspect_bin * 30.0 + 15.0))
    inputs = LabelFreeInputs.from_arrays(features=rng.normal(size=(e, 3)), posterior=np.eye(5)[predicted] * 0.8 + 0.04,
                                         aspect_estimate=np.stack([np.cos(two_a), np.sin(two_a)], axis=1))
    chosen = cross_validate(make_scorer("lookup"), inputs, after, groups)
    assert after[np.arange(e), chosen].mean() > 0.95
    shuffled = after[rng.permutation(e)]  # outcomes no longer follow the inputs
    scrambled = cross_validate(make_scorer("lookup"), inputs, shuffled, groups)
    assert shuffled[np.arange(e), scrambled].mean() < 0.5


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_diagnose_renders_in_batches_on_cuda(tmp_path):
    """On CUDA (the CPU path is test_diagnose_writes_every_key): a store made on the device, the
    command with --device cuda renders every draw in batches of two targets, reproduces the store's
    draw 0 byte for byte and writes its keys."""
    device = "cuda:0"
    from learn.cli.main import main
    from sonarsim import DatasetConfig, generate_dataset

    store = tmp_path / "store"
    config = DatasetConfig(target_count=SMALL_STORE_TARGETS, seed=6, sonar=DatasetConfig().sonar.replace(
        rays_per_bin=1, along_track_rays=1))
    generate_dataset(config, store, device=device)
    ckpt = tmp_path / "m.pt"
    assert main(["train", "--model", "gmvatr-avg", "--data", str(store), "--out", str(ckpt), "--epochs", "1",
                 "--batch-size", "4", "--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cuda",
                 "--no-progress"]) == 0
    out = tmp_path / "diagnostic.json"
    assert main(["diagnose", "--checkpoint", str(ckpt), "--data", str(store), "--split", "all", "--max-targets", "6",
                 "--draws", "3", "--batch-targets", "2", "--view-count", "1.3", "--resamples", "100", "--device", "cuda",
                 "--no-progress", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["draw0_matches_store"]["identical"] == 6 and result["draw_count"] == 3
    assert "cuda" in result["provenance"]["device"] and len(list((tmp_path / "diagnostic.parts").iterdir())) == 3


def test_diagnose_accepts_a_few_pixels_of_one_target_changed_and_counts_them(small_store, tmp_path, monkeypatch):
    """A draw 0 that differs from the store in a few pixels of one target (what the CUDA BVH's choice
    between triangles sharing an edge does when a launch holds other targets) is accepted, and the
    check counts it; the same change to half of a target's pixels is refused."""
    import sonarsim.dataset.redraw as redraw
    from learn.cli.main import main

    ckpt = tmp_path / "m.pt"
    assert main(["train", "--model", "gmvatr-avg", "--data", str(small_store), "--out", str(ckpt), "--epochs", "1",
                 "--batch-size", "4", "--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu",
                 "--no-progress"]) == 0
    original = redraw.render_redraws

    def changed(pixels):
        def render(*args, **kwargs):
            for index, images in enumerate(original(*args, **kwargs)):
                images = images.copy()
                if index == 0:
                    images[0, 0, 0].reshape(-1)[:pixels] += 1e-3  # target 0, draw 0, view 0
                yield images
        return render

    args = ["diagnose", "--checkpoint", str(ckpt), "--data", str(small_store), "--split", "all", "--max-targets", "40",
            "--draws", "2", "--view-count", "1.3", "--resamples", "100", "--device", "cpu", "--no-progress"]
    monkeypatch.setattr(redraw, "render_redraws", changed(3))
    out = tmp_path / "few.json"
    assert main([*args, "--out", str(out), "--work", str(tmp_path / "few.parts")]) == 0
    check = json.loads(out.read_text())["draw0_matches_store"]
    from learn.dataset.store import open_store

    pixels = int(np.prod(open_store(small_store)["images"].shape[2:]))
    assert check["differing"] == 1 and check["identical"] == check["targets_checked"] - 1
    assert check["max_pixel_share"] == pytest.approx(3 / (6 * pixels))
    monkeypatch.setattr(redraw, "render_redraws", changed(3 * pixels))  # half of target 0's six views
    assert main([*args, "--out", str(tmp_path / "half.json"), "--work", str(tmp_path / "half.parts")]) == 2
    assert not (tmp_path / "half.json").exists()
