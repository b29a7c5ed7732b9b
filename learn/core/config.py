"""Configuration of the multi-view classifiers and their training.

Frozen dataclasses, one per component, whose defaults are the paper's values where the paper gives
one ("Learning Which Side to Scan", Sec. III-B and IV-D) and a documented choice of ours where it is
silent. A config converts to a JSON-ready dict with :func:`config_to_dict` and back with the
``from_dict`` classmethods, which reject unknown keys with a one-line :class:`ConfigError`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Any

from sonarsim.core.errors import ConfigError

__all__ = [
    "AugmentConfig",
    "EncoderArch",
    "EncoderConfig",
    "Fusion",
    "ModelConfig",
    "ModelKind",
    "Pooling",
    "TrainConfig",
    "config_to_dict",
]


class ModelKind(enum.StrEnum):
    """The classifiers of the paper (Table I and II)."""

    GMVATR_AVG = "gmvatr-avg"
    """GMVATR on the angular view graph (ours in the paper)."""
    GMVATR = "gmvatr"
    """GMVATR ablation: fully connected view graph, all edge weights 1."""
    VIEW_GCN = "view-gcn"
    """The same GNN on a k-nearest-neighbour view graph over angle, on a ring."""
    SV = "sv"
    """Single-view classifier; views fused by max (SV+OR) or mean (SV+MEAN) of probabilities."""
    IMVP = "imvp"
    """Two-head classifier (class, volume bin) whose per-view outputs feed a Bayes net."""


GRAPH_KINDS = frozenset({ModelKind.GMVATR_AVG, ModelKind.GMVATR, ModelKind.VIEW_GCN})
"""Kinds whose views are aggregated by the GCN stack, trained with subgraph augmentation."""


class EncoderArch(enum.StrEnum):
    """View encoder backbones (ResNets)."""

    COMPACT = "compact"
    """Narrow ResNet of basic residual blocks (torchvision's layout): the default, small and CPU-fast."""
    RESNET50 = "resnet50"
    """torchvision ResNet-50 with a one-channel stem, as in the paper."""


class Fusion(enum.StrEnum):
    """How the single-view classifier combines per-view class probabilities."""

    MEAN = "mean"
    """SV+MEAN: p(X) = (1/k) sum_i p(x_i)."""
    OR = "or"
    """SV+OR: p(X) = max_i p(x_i), renormalised over classes."""


class Pooling(enum.StrEnum):
    """Graph readout after the last GCNConv layer."""

    MEAN = "mean"
    """Mean over the graph's nodes: a readout that does not grow with the number of views."""
    MAX = "max"
    """Element-wise max over the graph's nodes."""


INPUT_TRANSFORMS = ("db", "log1p", "linear")
"""The encoder's input transforms (:class:`learn.classifiers.encoder.SonarInputNorm`)."""


@dataclass(frozen=True)
class EncoderConfig:
    """The CNN that embeds one single-channel sonar view."""

    arch: EncoderArch = EncoderArch.COMPACT
    """backbone; the paper used ResNet-50 (ImageNet weights, which cannot be downloaded here)"""
    stage_widths: tuple[int, ...] = (16, 32, 64, 96)
    """compact only: channels of the four residual stages; the feature size is the last one"""
    stage_blocks: tuple[int, ...] = (2, 2, 2, 2)
    """compact only: BasicBlocks per stage ((2, 2, 2, 2) is ResNet-18's depth)"""
    stem_stride: int = 2
    """compact only: stride of the 5x5 stem convolution (no max-pool follows it), [px]"""
    input_transform: str = "db"
    """what the network sees, one of ``INPUT_TRANSFORMS``, before per-image standardisation: 'db'
    (10 log10(x + floor), the operator's view: shadows and seabed apart), 'log1p' (log(1 + x),
    the shipped checkpoints': near-linear at seabed levels, so shadows barely show) or 'linear'"""
    input_floor_db: float = -46.0
    """'db' only: the noise-equivalent level added before the logarithm [dB re one image unit]:
    the sonar equation's noise floor at the default physical geometry's patch centre
    (``sonarsim.physics.sonar_equation.noise_floor``), which keeps shadows finite at the level the sonar
    can resolve"""

    def __post_init__(self) -> None:
        object.__setattr__(self, "arch", _enum_value(EncoderArch, self.arch, "encoder.arch"))
        if self.input_transform not in INPUT_TRANSFORMS:
            raise ConfigError(f"encoder input_transform must be one of {', '.join(INPUT_TRANSFORMS)} "
                              f"(got {self.input_transform!r})")
        if not math.isfinite(self.input_floor_db):
            raise ConfigError(f"encoder input_floor_db must be finite (got {self.input_floor_db!r})")
        object.__setattr__(self, "stage_widths", tuple(int(w) for w in self.stage_widths))
        object.__setattr__(self, "stage_blocks", tuple(int(b) for b in self.stage_blocks))
        if len(self.stage_widths) != len(self.stage_blocks) or not self.stage_widths:
            raise ConfigError(
                f"encoder stage_widths {self.stage_widths} and stage_blocks {self.stage_blocks} "
                "must be non-empty and of equal length"
            )
        if min(self.stage_widths) < 1 or min(self.stage_blocks) < 1:
            raise ConfigError(f"encoder stage widths and blocks must be >= 1 (got "
                              f"{self.stage_widths}, {self.stage_blocks})")
        if self.stem_stride < 1:
            raise ConfigError(f"encoder stem_stride must be >= 1 (got {self.stem_stride})")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EncoderConfig:
        """Build from :func:`config_to_dict` output; unknown keys raise :class:`ConfigError`.

        A config written before ``input_transform`` existed (the shipped checkpoints) holds
        ``log_intensity`` instead: true reads as 'log1p', false as 'linear', so that it gives the
        features it was trained with.
        """
        data = dict(data)
        if "log_intensity" in data:
            log_intensity = bool(data.pop("log_intensity"))
            data.setdefault("input_transform", "log1p" if log_intensity else "linear")
        return _from_dict(cls, data, "encoder config")


@dataclass(frozen=True)
class ModelConfig:
    """A multi-view classifier: encoder, view graph, GNN and heads."""

    kind: ModelKind = ModelKind.GMVATR_AVG
    """which classifier"""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """view encoder"""
    class_count: int = 5
    """target classes (cylinder, cone, block, pyramid, rock)"""
    view_count: int = 6
    """K, the views of a full OID pattern; view k sits at 2*pi*k/K [rad] from the first contact"""
    gnn_hidden: int = 64
    """hidden width of every GCNConv layer (paper: 64)"""
    gnn_layers: int = 3
    """GCNConv layers (paper: 3)"""
    pooling: Pooling = Pooling.MEAN
    """graph readout before the final linear layer (paper: unspecified)"""
    avg_hidden: int = 16
    """hidden width of the AVG edge MLP (paper: two FC layers, width unspecified)"""
    knn_k: int = 2
    """View-GCN: neighbours per view on the angle ring (ties at the k-th distance all kept)"""
    fusion: Fusion = Fusion.MEAN
    """SV: default fusion rule; evaluation may override it"""
    dropout: float = 0.0
    """dropout before the final linear layer of the GNN and of the SV/IMVP heads"""
    volume_bin_edges_m3: tuple[float, ...] = (0.02, 0.035, 0.05)
    """IMVP: target volume bin edges [m^3]; len + 1 bins (authors: 0.02 / 0.035 / 0.05 -> 4)"""
    aspect_bins: int = 6
    """IMVP: aspect states of the Bayes net, 1 (no aspect) or view_count"""
    bayes_prior_count: float = 1.0
    """IMVP: Dirichlet pseudo count per CPT cell when fitting the Bayes net (K2 prior at 1)"""

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", _enum_value(ModelKind, self.kind, "model kind"))
        object.__setattr__(self, "pooling", _enum_value(Pooling, self.pooling, "pooling"))
        object.__setattr__(self, "fusion", _enum_value(Fusion, self.fusion, "fusion"))
        if isinstance(self.encoder, dict):
            object.__setattr__(self, "encoder", EncoderConfig.from_dict(self.encoder))
        object.__setattr__(self, "volume_bin_edges_m3",
                           tuple(float(e) for e in self.volume_bin_edges_m3))
        for name in ("class_count", "view_count", "gnn_hidden", "gnn_layers", "avg_hidden", "knn_k"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"model {name} must be >= 1 (got {getattr(self, name)})")
        if self.class_count < 2:
            raise ConfigError(f"model class_count must be >= 2 (got {self.class_count})")
        if self.aspect_bins not in (1, self.view_count):
            raise ConfigError(f"model aspect_bins must be 1 or view_count={self.view_count} "
                              f"(got {self.aspect_bins})")
        edges = self.volume_bin_edges_m3
        if not edges or any(b <= a for a, b in zip(edges, edges[1:])):
            raise ConfigError(f"volume_bin_edges_m3 must be non-empty and increasing (got {edges})")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"model dropout must be in [0, 1) (got {self.dropout})")
        if self.bayes_prior_count <= 0:
            raise ConfigError(f"bayes_prior_count must be > 0 (got {self.bayes_prior_count})")

    @property
    def volume_bin_count(self) -> int:
        """Number of IMVP volume bins (edges + 1)."""
        return len(self.volume_bin_edges_m3) + 1

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Build from :func:`config_to_dict` output; unknown keys raise :class:`ConfigError`."""
        data = dict(data)
        if isinstance(data.get("encoder"), dict):
            data["encoder"] = EncoderConfig.from_dict(data["encoder"])
        return _from_dict(cls, data, "model config")


@dataclass(frozen=True)
class AugmentConfig:
    """Sonar-appropriate RandAugment (see :mod:`learn.dataset.augment`)."""

    enabled: bool = True
    """apply RandAugment to every training view"""
    num_ops: int = 2
    """N, operations drawn per view (with replacement; identity is one of them)"""
    magnitude: float = 0.5
    """M in [0, 1], strength of every operation as a fraction of its maximum"""
    along_track_axis: int = 0
    """image axis along the vehicle track (0: rows are pings); stretches act on this axis only"""
    noise_reference: str = "median"
    """level the added noise is scaled to: 'median' (the image's median pixel, the seabed's level,
    so the noise stays below the seabed and shadows stay dark) or 'mean' (the image's mean, which
    glints raise several times above the seabed, so the noise fills shadows; configs written before
    this field)"""

    def __post_init__(self) -> None:
        if self.noise_reference not in ("median", "mean"):
            raise ConfigError(f"augment noise_reference must be median or mean (got {self.noise_reference!r})")
        if self.num_ops < 0:
            raise ConfigError(f"augment num_ops must be >= 0 (got {self.num_ops})")
        if not 0.0 <= self.magnitude <= 1.0:
            raise ConfigError(f"augment magnitude must be in [0, 1] (got {self.magnitude})")
        if self.along_track_axis not in (0, 1):
            raise ConfigError(f"augment along_track_axis must be 0 or 1 (got {self.along_track_axis})")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AugmentConfig:
        """Build from :func:`config_to_dict` output; unknown keys raise :class:`ConfigError`. A
        config written before ``noise_reference`` existed reads as 'mean', as it was trained."""
        return _from_dict(cls, {"noise_reference": "mean", **data}, "augment config")


@dataclass(frozen=True)
class TrainConfig:
    """One training run of one classifier (``python -m learn train``)."""

    data_path: str
    """dataset store (Zarr group written by ``sonarsim dataset``)"""
    out_path: str
    """checkpoint weights file to write (.pt); the sidecar, log and curve go beside it"""
    model: ModelConfig = field(default_factory=ModelConfig)
    """classifier to train; view_count and class_count are taken from the store"""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    """image augmentation"""
    epochs: int = 40
    """passes over the training split (paper: unspecified)"""
    batch_size: int = 64
    """targets per step, each with all its views (authors: 64)"""
    lr: float = 3e-4
    """AdamW learning rate (authors: Adam at 3e-4)"""
    weight_decay: float = 1e-2
    """AdamW decoupled weight decay (torch's default)"""
    cosine_schedule: bool = True
    """decay the learning rate to zero over the run with a cosine (False: constant)"""
    grad_clip_norm: float = 5.0
    """clip the global gradient norm (0 disables)"""
    shuffle_capture_order: bool = True
    """train each subgraph with its views in a random capture order, so the AVG's slot inputs
    i, j see every order a survey can produce"""
    mixed_precision: bool = True
    """autocast to ``autocast_dtype``, on CUDA only (authors: fp16)"""
    autocast_dtype: str = "float16"
    """dtype of the autocast regions with ``mixed_precision``: float16 (with a gradient scaler, as
    the authors) or bfloat16 (no scaler: float32's exponent range)"""
    channels_last: bool = False
    """keep the encoder's weights and input images in channels-last memory layout (tensor-core
    convolutions on CUDA prefer it)"""
    seed: int = 0
    """seed of random, numpy and torch"""
    device: str = "cpu"
    """torch device, e.g. cpu or cuda:0"""
    workers: int = 0
    """DataLoader worker processes (0 reads in the main process)"""
    preload: bool = True
    """read the train and val images into memory once instead of per target per epoch"""
    eval_batch_size: int = 64
    """targets per batch during validation and test"""
    save_dtype: str = "float16"
    """dtype of the saved floating weights: float16 (half the size) or float32"""
    encoder_weights: str | None = None
    """optional weights file to initialise the encoder (state dict or a learn checkpoint)"""
    cpt_split: str = "train"
    """IMVP: split whose (non-augmented) predictions fit the Bayes net's CPTs"""
    max_targets: int | None = None
    """use at most this many targets per split (debugging; None uses all)"""
    time_limit_s: float | None = None
    """stop after the first epoch that ends past this wall time [s], keeping the best epoch so far
    (None: run every epoch); the sidecar records how many epochs ran"""
    fit_schedule_to_time_limit: bool = True
    """with ``time_limit_s`` and the cosine schedule: after epoch 2, cut the epoch budget to the
    epochs run plus those the rest of the time limit holds at epoch 2's rate (epoch 1 carries the
    warm-up), and decay the learning rate over that budget,
    so that a run ended by its time limit has annealed instead of stopping at a high rate"""
    progress: bool = True
    """show a tqdm progress bar"""
    patience_epochs: int | None = None
    """early stopping: stop once the validation balanced accuracy has not risen by more than
    ``min_delta`` for this many epochs, keeping the best epoch (None: run every epoch)"""
    min_delta: float = 0.0
    """early stopping: smallest rise of the validation balanced accuracy that counts"""
    min_epochs: int = 0
    """early stopping: the plateau rule may stop a run only once this many epochs have run (a small
    store's run can sit at the majority-class accuracy for its first epochs before it learns)"""
    resume: bool = False
    """write NAME.resume.pt after every epoch and continue from it when started again
    (:mod:`learn.classifiers.resume`)"""
    class_balanced_loss: bool = False
    """weight each target's loss by N / (C n_c), n_c the training split's targets of its class, so
    that every class weighs the same in the loss (rocks are about half of a store's targets)"""
    evaluate_test: bool = True
    """score the finished model on the test split for its sidecar's ``test_accuracy``; off, the
    test split is never read (its ``test_accuracy`` is null), as a pre-registered study needs"""
    train_targets: int | None = None
    """learn from a seeded subset of this many targets of ``train_split`` (a training-set-size
    curve; None: all of it); the validation split stays whole"""
    train_subset_seed: int = 0
    """seed of the ``train_targets`` subset: a fixed permutation of the split whose first
    ``train_targets`` targets are kept, so a smaller subset is part of every larger one"""
    train_split: str = "train"
    """split the classifier learns from: ``train``, or ``train-fit`` to leave the policy's part
    of the train split (``train-policy``, :mod:`learn.dataset.holdout`) unseen by the classifier"""

    def __post_init__(self) -> None:
        if isinstance(self.model, dict):
            object.__setattr__(self, "model", ModelConfig.from_dict(self.model))
        if isinstance(self.augment, dict):
            object.__setattr__(self, "augment", AugmentConfig.from_dict(self.augment))
        if self.epochs < 1:
            raise ConfigError(f"epochs must be >= 1 (got {self.epochs})")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1 (got {self.batch_size})")
        if self.eval_batch_size < 1:
            raise ConfigError(f"eval_batch_size must be >= 1 (got {self.eval_batch_size})")
        if not math.isfinite(self.lr) or self.lr <= 0:
            raise ConfigError(f"lr must be a finite number > 0 (got {self.lr})")
        if self.weight_decay < 0:
            raise ConfigError(f"weight_decay must be >= 0 (got {self.weight_decay})")
        if self.workers < 0:
            raise ConfigError(f"workers must be >= 0 (got {self.workers})")
        if self.save_dtype not in ("float16", "float32"):
            raise ConfigError(f"save_dtype must be float16 or float32 (got {self.save_dtype})")
        if self.autocast_dtype not in ("float16", "bfloat16"):
            raise ConfigError(f"autocast_dtype must be float16 or bfloat16 (got {self.autocast_dtype!r})")
        if self.cpt_split not in ("train", "val"):
            raise ConfigError(f"cpt_split must be train or val (got {self.cpt_split})")
        if self.max_targets is not None and self.max_targets < 1:
            raise ConfigError(f"max_targets must be >= 1 (got {self.max_targets})")
        if self.train_targets is not None and self.train_targets < 1:
            raise ConfigError(f"train_targets must be >= 1 (got {self.train_targets})")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ConfigError(f"time_limit_s must be > 0 seconds (got {self.time_limit_s})")
        if self.patience_epochs is not None and self.patience_epochs < 1:
            raise ConfigError(f"patience_epochs must be >= 1 (got {self.patience_epochs})")
        if not self.min_delta >= 0:
            raise ConfigError(f"min_delta must be >= 0 (got {self.min_delta})")
        if self.min_epochs < 0:
            raise ConfigError(f"min_epochs must be >= 0 (got {self.min_epochs})")
        if self.train_split not in ("train", "train-fit"):
            raise ConfigError(f"train_split must be train or train-fit (got {self.train_split!r})")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from :func:`config_to_dict` output; unknown keys raise :class:`ConfigError`."""
        return _from_dict(cls, data, "train config")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a config dataclass (enums as strings, tuples as lists).

    Args:
        config: any dataclass instance of this module.

    Returns:
        Nested dict of plain Python values.
    """

    def plain(value: Any) -> Any:
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return plain(dataclasses.asdict(config))


def _enum_value(enum_type: type[enum.Enum], value: Any, what: str) -> Any:
    try:
        return enum_type(value)
    except ValueError:
        choices = ", ".join(m.value for m in enum_type)
        raise ConfigError(f"{what} must be one of {choices} (got {value!r})") from None


def _from_dict(cls: type, data: dict[str, Any], what: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{what} has unknown keys {unknown}; it was written by another version")
    values = dict(data)
    for f in dataclasses.fields(cls):
        if f.name in values and isinstance(values[f.name], list):
            values[f.name] = tuple(values[f.name])
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"{what} is incomplete: {exc}") from None
