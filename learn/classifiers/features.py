"""Feature tables: every view's frozen-encoder features of every target of one split.

:class:`FeatureSet` holds them in numpy (loaded from an exported table, or encoded from a store),
:class:`DeviceFeatures` on a torch device indexed by (target, rotation, slot), the form the
rollouts, the V-QF network and the policies read. Episodes are (target, first-view rotation)
pairs: :func:`all_episodes`, :func:`sample_episodes`. Slot s of rotation r is physical view
``(r + s) mod K``, at ``(angles_rad[n, (r+s) % K] - angles_rad[n, r]) mod 2 pi`` [rad] from it
(the rules of the V-QF MDP are in :mod:`learn.rl.env`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sonarsim.core.errors import ConfigError
from learn.core.errors import DatasetError

__all__ = ["DeviceFeatures", "FeatureSet", "all_episodes", "gather_padded", "sample_episodes"]

_TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------------------------
# Data: per-target features of every physical view
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FeatureSet:
    """Frozen-encoder features of every view of every target of one split.

    Args:
        features: float32 [N, K, F], physical view k of target n (any float dtype is converted).
        angles_rad: float32 [N, K], view k's angle from the target's view 0 [rad].
        classes: int64 [N], true class.
        class_names: class names in label order (may be empty).
        info: JSON-ready provenance (source file, split, classifier sha256, ...).
        aspect_deg: float32 [N, K], the target's yaw minus view k's heading [deg], where the table
            has it (stores with poses); ``angles_rad`` is then ``radians(aspect[:, 0] - aspect)`` mod 2 pi.
    """

    features: np.ndarray
    angles_rad: np.ndarray
    classes: np.ndarray
    class_names: tuple[str, ...] = ()
    info: Mapping[str, Any] = field(default_factory=dict)
    aspect_deg: np.ndarray | None = None

    def __post_init__(self) -> None:
        features = np.asarray(self.features, dtype=np.float32)
        angles = np.asarray(self.angles_rad, dtype=np.float32)
        classes = np.asarray(self.classes, dtype=np.int64)
        if features.ndim != 3 or features.shape[0] < 1 or features.shape[1] < 2:
            raise DatasetError(f"features must be [N, K, F] with N >= 1 and K >= 2 (got {features.shape})")
        if angles.shape != features.shape[:2]:
            raise DatasetError(f"angles_rad must be [N, K] = {features.shape[:2]} (got {angles.shape})")
        if classes.shape != features.shape[:1]:
            raise DatasetError(f"classes must be [N] = ({features.shape[0]},) (got {classes.shape})")
        if not np.isfinite(features).all():
            raise DatasetError("features contain NaN or infinite values")
        if classes.min() < 0:
            raise DatasetError(f"classes must be >= 0 (got {classes.min()})")
        if self.aspect_deg is not None:
            aspect = np.asarray(self.aspect_deg, dtype=np.float32)
            if aspect.shape != features.shape[:2]:
                raise DatasetError(f"aspect_deg must be [N, K] = {features.shape[:2]} (got {aspect.shape})")
            object.__setattr__(self, "aspect_deg", aspect)
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "angles_rad", angles)
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "class_names", tuple(str(name) for name in self.class_names))
        object.__setattr__(self, "info", dict(self.info))

    @property
    def target_count(self) -> int:
        """N."""
        return int(self.features.shape[0])

    @property
    def view_count(self) -> int:
        """K."""
        return int(self.features.shape[1])

    @property
    def feature_dim(self) -> int:
        """F."""
        return int(self.features.shape[2])

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, source: str | None = None) -> FeatureSet:
        """From a table as returned by :func:`learn.classifiers.export_features.load_feature_table`.

        Raises:
            DatasetError: the table has no ``features`` (exported with ``--no-features``).
        """
        if "features" not in table:
            where = f" {source}" if source else ""
            raise DatasetError(f"feature table{where} has no per-view features; export it with `python -m learn export-features` without --no-features")
        info = {key: table[key] for key in ("split", "model_kind", "checkpoint_sha256") if key in table}
        if source is not None:
            info["source"] = source
        return cls(table["features"], table["angles_rad"], table["classes"],
                   tuple(table.get("class_names", ())), info, table.get("aspect_deg"))

    @classmethod
    def load(cls, path: str | Path) -> FeatureSet:
        """Read a feature table ``.npz`` written by ``python -m learn export-features``."""
        from learn.classifiers.checkpoint import file_sha256
        from learn.classifiers.export_features import load_feature_table

        table = load_feature_table(path)
        data = cls.from_table(table, source=str(path))
        data.info["file_sha256"] = file_sha256(path)
        return data

    @classmethod
    def from_store(cls, classifier_checkpoint: str | Path, store: str | Path, split: str, *,
                   device: torch.device | str = "cpu", batch_size: int = 64, progress: bool = False) -> FeatureSet:
        """Encode one split of a dataset store with a classifier's (frozen) encoder.

        Args:
            classifier_checkpoint: the classifier's weights (.pt) or sidecar.
            store: dataset store directory.
            split: ``train``, ``val``, ``test`` or ``all``.
            device: where to run the encoder.
            batch_size: targets per encoder batch.
            progress: show a progress bar.
        """
        from learn.classifiers.checkpoint import load_checkpoint
        from learn.dataset.store import ViewStackDataset
        from learn.classifiers.evaluate import encode_dataset

        loaded = load_checkpoint(classifier_checkpoint, device=device)
        config = loaded.model.config
        dataset = ViewStackDataset(store, split, volume_bin_edges_m3=config.volume_bin_edges_m3,
                                   aspect_bin_count=config.aspect_bins)
        if dataset.info.view_count != config.view_count:
            raise ConfigError(f"store {store} has {dataset.info.view_count} views, the classifier expects "
                              f"{config.view_count}")
        encoded = encode_dataset(loaded.model, dataset, device=torch.device(device), batch_size=batch_size,
                                 progress=progress)
        info = {"source": str(store), "split": split, "model_kind": config.kind.value,
                "checkpoint_sha256": str(loaded.sidecar.get("weights_sha256"))}
        return cls(encoded.features.numpy(), encoded.angles_rad.numpy(), encoded.labels.numpy(),
                   dataset.info.class_names, info)

    def slot_views(self, target: int, rotation: int) -> tuple[np.ndarray, np.ndarray]:
        """The K views of one episode, by slot.

        Args:
            target: row n.
            rotation: r, the physical view that is the first contact.

        Returns:
            features: float32 [K, F], row s = physical view (r + s) mod K.
            angles_rad: float32 [K], slot s's angle from the first contact, in [0, 2 pi) [rad].
        """
        physical = (rotation + np.arange(self.view_count)) % self.view_count
        angles = np.mod(self.angles_rad[target, physical].astype(np.float64)
                        - float(self.angles_rad[target, rotation]), _TWO_PI)
        return self.features[target, physical], angles.astype(np.float32)


def all_episodes(data: FeatureSet, *, all_rotations: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Every (target, rotation) episode of a split: int64 targets [E] and rotations [E].

    With ``all_rotations`` E = N*K (target-major); otherwise E = N, all rotation 0.
    """
    rotation_count = data.view_count if all_rotations else 1
    targets = np.repeat(np.arange(data.target_count, dtype=np.int64), rotation_count)
    rotations = np.tile(np.arange(rotation_count, dtype=np.int64), data.target_count)
    return targets, rotations


def sample_episodes(data: FeatureSet, episode_count: int, rng: np.random.Generator, *,
                    all_rotations: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A seeded sample, without replacement, of ``episode_count`` (target, rotation) episodes."""
    targets, rotations = all_episodes(data, all_rotations=all_rotations)
    if episode_count >= targets.size:
        return targets, rotations
    chosen = np.sort(rng.choice(targets.size, size=episode_count, replace=False))
    return targets[chosen], rotations[chosen]


# ---------------------------------------------------------------------------------------------
# Torch-side episode state
# ---------------------------------------------------------------------------------------------


class DeviceFeatures:
    """A :class:`FeatureSet` on a device, indexed by (target, rotation, slot).

    Attributes:
        features: float32 [N, K, F] by physical view.
        slot_angles_rad: float32 [N, K, K], [n, r, s] = angle of slot s when physical view r is
            the first contact [rad], in [0, 2 pi).
        physical_view: int64 [K, K], [r, s] = (r + s) mod K.
        classes: int64 [N].
    """

    def __init__(self, data: FeatureSet, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.source = data
        view_count = data.view_count
        self.view_count = view_count
        slots = np.arange(view_count)
        physical = (slots[:, None] + slots[None, :]) % view_count
        angles = data.angles_rad.astype(np.float64)
        slot_angles = np.mod(angles[:, physical] - angles[:, :, None], _TWO_PI)
        self.features = torch.as_tensor(data.features, dtype=torch.float32, device=self.device)
        self.slot_angles_rad = torch.as_tensor(slot_angles, dtype=torch.float32, device=self.device)
        self.physical_view = torch.as_tensor(physical, dtype=torch.long, device=self.device)
        self.classes = torch.as_tensor(data.classes, dtype=torch.long, device=self.device)

    @property
    def target_count(self) -> int:
        return int(self.features.shape[0])

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[2])

    def gather_nodes(self, target: torch.Tensor, rotation: torch.Tensor,
                     slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The flat node tensors of B captured view sets, for ``classify_features`` and the Q-network.

        Args:
            target: int64 [B].
            rotation: int64 [B].
            slots: int64 [B, K], slots in capture order, -1 after the last (a prefix of each row).

        Returns:
            features: float32 [V, F], each set's rows contiguous and in capture order.
            angles_rad: float32 [V], angles from the first contact [rad].
            batch: int64 [V], the set of each row (non-decreasing).
        """
        features, angles, captured = self.gather_padded(target, rotation, slots)
        rows = torch.arange(slots.shape[0], device=slots.device)[:, None].expand_as(slots)
        return features[captured], angles[captured], rows[captured]

    def gather_padded(self, target: torch.Tensor, rotation: torch.Tensor,
                      slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The node tensors of B captured view sets, one row of K per set (for the Q-network).

        Args:
            target, rotation, slots: as :meth:`gather_nodes`.

        Returns:
            features: float32 [B, K, F], column c = the c-th captured view (padding: slot 0's row).
            angles_rad: float32 [B, K], angles from the first contact [rad] (padding: 0).
            captured: bool [B, K], column c holds a captured view.
        """
        return gather_padded(self.features, self.slot_angles_rad, self.physical_view, target, rotation, slots)


def gather_padded(features: torch.Tensor, slot_angles_rad: torch.Tensor, physical_view: torch.Tensor,
                  target: torch.Tensor, rotation: torch.Tensor,
                  slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:meth:`DeviceFeatures.gather_padded` as a function of the tables (``torch.func.vmap`` maps it
    over the tables of several runs, :mod:`learn.rl.dqn_group`).

    Args:
        features, slot_angles_rad, physical_view: a :class:`DeviceFeatures`'s tables.
        target, rotation, slots: as :meth:`DeviceFeatures.gather_nodes`.

    Returns:
        As :meth:`DeviceFeatures.gather_padded`.
    """
    captured = slots >= 0
    safe = slots.clamp(min=0)
    physical = physical_view[rotation[:, None], safe]  # [B, K]
    gathered = features[target[:, None], physical]
    angles = slot_angles_rad[target[:, None], rotation[:, None], safe]
    return gathered, angles, captured
