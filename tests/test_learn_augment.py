"""Tests of subgraph augmentation and the sonar RandAugment."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from learn.dataset.augment import AUGMENT_OPS, SonarRandAugment, SubsetPlan, enumerate_subsets, subset_mask, subset_weights
from learn.core.config import AugmentConfig
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)


def test_all_63_subsets_of_six_views():
    """Six views have 63 distinct non-empty subsets, C(6, i) of each size i."""
    subsets = enumerate_subsets(6)
    assert len(subsets) == 63 and len(set(subsets)) == 63
    for size in range(1, 7):
        assert sum(len(s) == size for s in subsets) == math.comb(6, size)


def test_subset_weights_are_inverse_binomial_and_normalised():
    """Weights are proportional to 1/C(6, i), sum to 1, and every size totals 1/6."""
    subsets = enumerate_subsets(6)
    weights = subset_weights(subsets, 6)
    assert weights.sum() == pytest.approx(1.0)
    for size in range(1, 7):
        in_size = np.array([len(s) == size for s in subsets])
        assert weights[in_size].sum() == pytest.approx(1.0 / 6)
        np.testing.assert_allclose(weights[in_size], 1.0 / (6 * math.comb(6, size)))


def test_subset_mask_bits():
    """Slot k sets bit k."""
    assert subset_mask((0,)) == 1 and subset_mask((1, 3)) == 0b1010 and subset_mask(range(6)) == 63


@pytest.mark.parametrize("shuffle", [False, True])
def test_subset_plan_expansion(shuffle):
    """Expansion gives every target's 63 graphs, contiguous, the right views, weights summing to 1."""
    plan = SubsetPlan(6)
    expanded = plan.expand(3, "cpu", shuffle_order=shuffle, generator=torch.Generator().manual_seed(0))
    assert expanded.graph_count == 189 and expanded.node_view.shape[0] == 3 * 192
    assert bool((expanded.batch[1:] >= expanded.batch[:-1]).all())
    assert expanded.graph_weight.sum().item() == pytest.approx(1.0)
    for graph in (0, 70, 188):
        target, subset = divmod(graph, 63)
        views = expanded.node_view[expanded.batch == graph]
        assert sorted(views.tolist()) == [target * 6 + slot for slot in plan.subsets[subset]]
        assert int(expanded.graph_target[graph]) == target


def test_shuffled_capture_order_varies():
    """With shuffling on, some subset comes out in a non-ascending capture order."""
    plan = SubsetPlan(6)
    expanded = plan.expand(1, "cpu", shuffle_order=True, generator=torch.Generator().manual_seed(1))
    full = expanded.node_view[expanded.batch == 62].tolist()
    assert sorted(full) == list(range(6)) and full != list(range(6))


def test_randaugment_keeps_shape_and_non_negative_intensity():
    """Every operation drawn at full magnitude keeps shape, dtype, finiteness and intensity >= 0."""
    torch.manual_seed(0)
    images = torch.rand(64, 1, 32, 32) * 3
    augment = SonarRandAugment(AugmentConfig(num_ops=len(AUGMENT_OPS), magnitude=1.0))
    out = augment(images)
    assert out.shape == images.shape and out.dtype == images.dtype
    assert torch.isfinite(out).all() and (out >= 0).all()
    assert not torch.allclose(out, images)


def test_randaugment_off_is_identity():
    """Disabled, zero operations or zero magnitude leave images untouched."""
    images = torch.rand(4, 1, 16, 16)
    for config in (AugmentConfig(enabled=False), AugmentConfig(num_ops=0), AugmentConfig(magnitude=0.0)):
        assert torch.equal(SonarRandAugment(config)(images), images)


def test_randaugment_is_reproducible_under_a_seed():
    """The same torch seed gives the same augmented batch."""
    images = torch.rand(8, 1, 32, 32)
    augment = SonarRandAugment(AugmentConfig())
    torch.manual_seed(3)
    first = augment(images)
    torch.manual_seed(3)
    assert torch.equal(augment(images), first)


@pytest.mark.parametrize("reference, shadow_db_range", [("median", (-30.0, -7.0)), ("mean", (-5.0, 0.0))])
def test_noise_stays_below_the_seabed_so_shadows_stay_dark(monkeypatch, reference, shadow_db_range):
    """The noise operation alone, at the default magnitude, on a view with a bright glint: scaled to
    the median (the seabed's level) it leaves the shadow well below the seabed; scaled to the mean
    (configs written before noise_reference), which the glint raises, it fills the shadow."""
    count = 16
    rng = np.random.default_rng(0)
    view = rng.exponential(0.02, size=(120, 120))
    view[50:60, 40:60] = 10.0  # glint: the mean is about 8 times the seabed's
    view[50:70, 60:110] = rng.exponential(3e-5, size=(20, 50))  # shadow at the noise floor
    images = torch.tensor(np.broadcast_to(view, (count, 1, 120, 120)).copy(), dtype=torch.float32)
    real_randint = torch.randint

    def only_noise(*args, **kwargs):  # the operation draw: every image draws "noise"
        if len(args) == 2 and tuple(args[1]) == (count, 1):
            return torch.full((count, 1), AUGMENT_OPS.index("noise"), dtype=torch.long)
        return real_randint(*args, **kwargs)

    monkeypatch.setattr(torch, "randint", only_noise)
    torch.manual_seed(0)
    out = SonarRandAugment(AugmentConfig(num_ops=1, noise_reference=reference))(images).numpy()[:, 0]
    shadow = out[:, 52:68, 65:105].mean()
    seabed = out[:, 80:, :].mean()
    assert shadow_db_range[0] <= 10 * np.log10(shadow / seabed) <= shadow_db_range[1]


def test_old_augment_configs_keep_the_mean_reference():
    """New configs scale the noise to the median; a dict written before the field reads as 'mean'."""
    from learn.core.config import config_to_dict

    assert AugmentConfig().noise_reference == "median"
    old = {k: v for k, v in config_to_dict(AugmentConfig()).items() if k != "noise_reference"}
    assert AugmentConfig.from_dict(old).noise_reference == "mean"
    assert AugmentConfig.from_dict(config_to_dict(AugmentConfig())) == AugmentConfig()
