"""Training augmentation: subgraph augmentation and a sonar RandAugment.

**Subgraph augmentation** (paper, Sec. IV-D). A target with K views has 2^K - 1 non-empty view
subsets; every training step classifies all of them (the CNN runs once per view, the GNN once per
subset). A subset of i views has loss weight 1 / C(K, i), so every subset size contributes the
same total; the batch loss is the weighted mean, weights normalised to sum to 1.

**SonarRandAugment**. RandAugment (Cubuk et al., 2020, https://arxiv.org/abs/1909.13719) draws N
operations per image, uniformly with replacement, and applies each at a global magnitude M. Its
photometric operations for colour photographs (posterize, solarize, colour, equalize) and its
large rotations and shears have no meaning for side scan sonar, so the operation list is replaced
by sonar-plausible ones, all acting on linear intensity and keeping it non-negative:

=================  =====================================================  ======================
operation          what it mimics                                        at M = 1
=================  =====================================================  ======================
identity           --                                                     --
gain               overall gain / source level                           x2^(+-1)
gamma              contrast of returns (grazing angle, sediment)          exponent e^(+-0.4)
speckle            fewer independent looks (gamma-distributed speckle)    L = 4 looks
noise              additive receiver / reverberation noise                +0.3 median, exponential
blur               beam width and along-track resolution                  Gaussian sigma 1.5 px
ping_gain          ping-to-ping gain jitter (one factor per ping line)    sigma 0.25 in log
range_ramp         TVG mismatch (gain ramp across range)                  e^(+-0.5) edge to edge
translate          target off the patch centre (navigation error)         +-8 % of the size
stretch            along-track scale (vehicle speed vs ping rate)         +-10 %
=================  =====================================================  ======================

No flips and no rotations: flipping or turning the range axis would put the acoustic shadow on
the wrong side of the target, and flipping along track would mirror one view of a multi-view set
but not its angles. Signed operations draw their sign per image. Geometric operations fill with
border reflection, since the seabed continues beyond the patch.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from learn.core.config import AugmentConfig

__all__ = ["AUGMENT_OPS", "SonarRandAugment", "SubsetPlan", "enumerate_subsets", "subset_mask", "subset_weights"]

AUGMENT_OPS = ("identity", "gain", "gamma", "speckle", "noise", "blur", "ping_gain", "range_ramp",
              "translate", "stretch")
"""Operation names of :class:`SonarRandAugment`, in draw order."""


def enumerate_subsets(view_count: int) -> list[tuple[int, ...]]:
    """All non-empty subsets of the slots 0..K-1, by size then lexicographically.

    Args:
        view_count: K.

    Returns:
        2^K - 1 tuples of ascending slots.
    """
    return [subset for size in range(1, view_count + 1)
            for subset in itertools.combinations(range(view_count), size)]


def subset_weights(subsets: list[tuple[int, ...]], view_count: int) -> np.ndarray:
    """Loss weight of each subset, 1 / C(K, |s|), normalised to sum to 1.

    Args:
        subsets: subsets as from :func:`enumerate_subsets`.
        view_count: K.

    Returns:
        float64 [S]; over all 2^K - 1 subsets each size totals 1 / K.
    """
    raw = np.array([1.0 / math.comb(view_count, len(s)) for s in subsets], dtype=np.float64)
    return raw / raw.sum()


def subset_mask(slots: tuple[int, ...] | list[int]) -> int:
    """Bitmask of a set of slots (bit k set when slot k is in the set)."""
    mask = 0
    for slot in slots:
        mask |= 1 << int(slot)
    return mask


@dataclass(frozen=True)
class SubsetBatch:
    """A batch of targets expanded into all their view subsets (one graph per subset)."""

    node_view: torch.Tensor
    """int64 [M], row of each node in the flattened [B * K] view features"""
    batch: torch.Tensor
    """int64 [M], graph of each node, non-decreasing; within a graph, row order = capture order"""
    graph_count: int
    """B * S"""
    graph_target: torch.Tensor
    """int64 [B * S], target (0..B-1) of each graph"""
    graph_weight: torch.Tensor
    """float32 [B * S], loss weight of each graph (sums to 1 over the batch)"""


class SubsetPlan:
    """Node and graph indices for classifying every view subset of a batch of targets.

    Args:
        view_count: K.
        subsets: the subsets to use (default: all 2^K - 1).
    """

    def __init__(self, view_count: int, subsets: list[tuple[int, ...]] | None = None) -> None:
        self.view_count = view_count
        self.subsets = enumerate_subsets(view_count) if subsets is None else [tuple(s) for s in subsets]
        self.weights = subset_weights(self.subsets, view_count)
        self._node_slot = torch.tensor([slot for s in self.subsets for slot in s], dtype=torch.long)
        self._node_subset = torch.tensor([i for i, s in enumerate(self.subsets) for _ in s], dtype=torch.long)

    @property
    def subset_count(self) -> int:
        """S"""
        return len(self.subsets)

    def expand(self, target_count: int, device: torch.device | str, *, shuffle_order: bool = False,
               generator: torch.Generator | None = None) -> SubsetBatch:
        """Indices for ``target_count`` targets.

        Args:
            target_count: B.
            device: where the index tensors live.
            shuffle_order: give each subset a random capture order (else ascending slots).
            generator: random source for the order (on the CPU).

        Returns:
            The expanded batch.
        """
        view_count, subset_count = self.view_count, self.subset_count
        targets = torch.arange(target_count, dtype=torch.long)
        node_view = (targets[:, None] * view_count + self._node_slot[None, :]).reshape(-1)
        batch = (targets[:, None] * subset_count + self._node_subset[None, :]).reshape(-1)
        if shuffle_order:
            keys = batch.double() + torch.rand(batch.shape[0], generator=generator, dtype=torch.float64)
            node_view = node_view[torch.argsort(keys)]  # graphs stay contiguous, order within shuffles
        weights = torch.as_tensor(self.weights, dtype=torch.float32).repeat(target_count) / target_count
        return SubsetBatch(
            node_view=node_view.to(device),
            batch=batch.to(device),
            graph_count=target_count * subset_count,
            graph_target=targets.repeat_interleave(subset_count).to(device),
            graph_weight=weights.to(device),
        )


class SonarRandAugment(nn.Module):
    """RandAugment with sonar operations (module docstring), batched on the images' device.

    Args:
        config: N operations per image, magnitude M, along-track image axis.

    Shapes:
        images (V, 1, H, W) linear intensity >= 0 -> (V, 1, H, W) linear intensity >= 0
    """

    def __init__(self, config: AugmentConfig) -> None:
        super().__init__()
        self.config = config

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        if not cfg.enabled or cfg.num_ops == 0 or cfg.magnitude == 0.0:
            return images
        x = images.float().clamp_min(0.0)
        count, device = x.shape[0], x.device
        magnitude = cfg.magnitude
        choice = torch.randint(len(AUGMENT_OPS), (count, cfg.num_ops), device=device)

        def chosen(name: str) -> torch.Tensor:
            """float [V, 1, 1, 1]: 1 where the image drew operation ``name``."""
            drew = (choice == AUGMENT_OPS.index(name)).any(dim=1)
            return drew.float().view(-1, 1, 1, 1)

        def signed(scale: float) -> torch.Tensor:
            sign = torch.randint(0, 2, (count, 1, 1, 1), device=device).float() * 2 - 1
            return sign * scale * magnitude

        # Photometric operations: each is the identity where not drawn.
        x = x * torch.exp(chosen("gain") * signed(math.log(2.0)))
        mean = x.mean(dim=(-2, -1), keepdim=True).clamp_min(1e-6)
        gamma = torch.exp(chosen("gamma") * signed(0.4))
        x = mean * (x / mean).pow(gamma)
        # Every operation is computed for the whole batch and masked, even where no image drew it: a
        # test of whether any did would make the host wait for the device at every step.
        looks = torch.full_like(x, 4.0 / magnitude**2)
        # validate_args off: checking looks > 0 would make the host wait for the device at every step
        speckle = torch.distributions.Gamma(looks, looks, validate_args=False).sample()  # mean 1, variance 1/L
        x = x * torch.where(chosen("speckle") > 0, speckle, torch.ones_like(x))
        level = mean  # noise_reference 'mean': as configs written before the field were trained
        if cfg.noise_reference == "median":  # the seabed's level: glints do not raise the noise
            level = x.flatten(-2).median(dim=-1).values[..., None, None].clamp_min(1e-6)
        noise = torch.empty_like(x).exponential_() * (0.3 * magnitude) * level
        x = x + chosen("noise") * noise
        x = self._blur(x, chosen("blur").view(-1) * 1.5 * magnitude)
        along, across = (-2, -1) if cfg.along_track_axis == 0 else (-1, -2)
        ping_shape = [count, 1, 1, 1]
        ping_shape[along] = x.shape[along]
        ping_gain = torch.exp(torch.randn(ping_shape, device=device) * 0.25 * magnitude * chosen("ping_gain"))
        x = x * ping_gain
        ramp_shape = [1, 1, 1, 1]
        ramp_shape[across] = x.shape[across]
        ramp = torch.linspace(-0.5, 0.5, x.shape[across], device=device).view(ramp_shape)
        x = x * torch.exp(chosen("range_ramp") * signed(1.0) * ramp)
        x = self._warp(x, chosen("translate").view(-1), chosen("stretch").view(-1), magnitude,
                       cfg.along_track_axis)
        return x.clamp_min(0.0).to(images.dtype)

    @staticmethod
    def _blur(x: torch.Tensor, sigma_px: torch.Tensor) -> torch.Tensor:
        """Per-image separable Gaussian blur; sigma 0 leaves an image unchanged (a unit kernel)."""
        radius = 3
        offsets = torch.arange(-radius, radius + 1, device=x.device, dtype=x.dtype)
        safe_sigma = sigma_px.clamp_min(1e-3)[:, None]
        kernel = torch.exp(-0.5 * (offsets[None, :] / safe_sigma) ** 2)
        delta = (offsets == 0).to(x.dtype)[None, :].expand_as(kernel)
        kernel = torch.where((sigma_px > 0)[:, None], kernel, delta)
        kernel = kernel / kernel.sum(dim=1, keepdim=True)  # [V, 7]
        count = x.shape[0]
        grouped = x.reshape(1, count, *x.shape[-2:])
        grouped = F.pad(grouped, (radius, radius, radius, radius), mode="reflect")
        grouped = F.conv2d(grouped, kernel.view(count, 1, 1, -1), groups=count)
        grouped = F.conv2d(grouped, kernel.view(count, 1, -1, 1), groups=count)
        return grouped.reshape_as(x)

    @staticmethod
    def _warp(x: torch.Tensor, translate: torch.Tensor, stretch: torch.Tensor, magnitude: float,
              along_track_axis: int) -> torch.Tensor:
        """Per-image translation and along-track stretch in one resampling (the identity map where
        neither was drawn)."""
        count, device = x.shape[0], x.device
        shift = (torch.rand(count, 2, device=device) * 2 - 1) * 0.16 * magnitude * translate[:, None]
        scale = 1.0 + (torch.rand(count, device=device) * 2 - 1) * 0.10 * magnitude * stretch
        theta = torch.zeros(count, 2, 3, device=device, dtype=x.dtype)
        # affine_grid's first output coordinate is x (columns), the second y (rows).
        along_col = 1 if along_track_axis == 0 else 0
        theta[:, 0, 0] = 1.0
        theta[:, 1, 1] = 1.0
        theta[:, along_col, along_col] = 1.0 / scale
        theta[:, :, 2] = shift
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        return F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
