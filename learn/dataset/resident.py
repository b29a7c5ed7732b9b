"""A split held in device memory, and the seeded order of a training split's batches.

Training reads the same train and val splits every epoch. :class:`ResidentSplit` copies it to the training device
once (images in the store's dtype, converted to float32 per batch, which is exact for float16), so
a step indexes device memory instead of collating per-target host arrays and copying them over.
One resident split serves every run of a group (:mod:`learn.classifiers.train_group`).

:func:`epoch_batches` is the one definition of a run's data order: a permutation of the split per
epoch from the run's own generator, cut into batches (the last one shorter). The resident path and
the lazy path (``preload`` off, a DataLoader over the same batches) follow it alike.
"""

from __future__ import annotations

import numpy as np
import torch

from learn.dataset.store import ViewStack, ViewStackDataset

__all__ = ["ResidentSplit", "epoch_batches"]


def epoch_batches(target_count: int, batch_size: int, generator: torch.Generator) -> list[torch.Tensor]:
    """One epoch's batches of target positions: int64 CPU tensors, ceil(n / batch_size) of them.

    Args:
        target_count: n, targets in the split.
        batch_size: targets per batch.
        generator: the run's data-order generator (one ``randperm`` draw per epoch).
    """
    return list(torch.randperm(target_count, generator=generator).split(batch_size))


class ResidentSplit:
    """Every target of a split on one device, batched as :class:`ViewStack` records.

    Args:
        dataset: the split.
        device: where the tensors live.

    Shapes:
        images (n, K, 1, H, W) store dtype; batch(positions (B,)) -> ViewStack with images float32
        (B, K, 1, H, W) and the per-target fields of :class:`learn.dataset.store.ViewStack`.
    """

    def __init__(self, dataset: ViewStackDataset, device: torch.device) -> None:
        self.device = device
        self.images = torch.from_numpy(np.ascontiguousarray(dataset.all_images())).unsqueeze(2).to(device)
        self.label = torch.as_tensor(dataset.labels, dtype=torch.int64).to(device)
        self.angles_rad = torch.from_numpy(np.ascontiguousarray(dataset.angles_rad)).to(device)
        self.volume_bin = torch.as_tensor(dataset.volume_bins, dtype=torch.int64).to(device)
        self.aspect_bins = torch.as_tensor(dataset.aspect_bins, dtype=torch.int64).to(device)
        self.index = torch.as_tensor(dataset.indices, dtype=torch.int64).to(device)

    def __len__(self) -> int:
        return int(self.label.shape[0])

    def batch(self, positions: torch.Tensor) -> ViewStack:
        """The targets at ``positions`` (int64 [B], on any device)."""
        positions = positions.to(self.device, non_blocking=True)
        return ViewStack(images=self.images[positions].float(), label=self.label[positions],
                         angles_rad=self.angles_rad[positions], volume_bin=self.volume_bin[positions],
                         aspect_bins=self.aspect_bins[positions], index=self.index[positions])
