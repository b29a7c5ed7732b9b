"""One training loop for every classifier (``python -m learn train``).

Per step, a batch of targets with all K views each is augmented (:class:`SonarRandAugment`, per
view) and encoded once; then, by model kind:

- graph models (``gmvatr-avg``, ``gmvatr``, ``view-gcn``): subgraph augmentation, i.e. every one
  of the 2^K - 1 view subsets of every target is classified, each with a random capture order,
  and the cross entropies are averaged with weights 1 / C(K, |subset|);
- ``sv``: cross entropy of every view on its own;
- ``imvp``: cross entropy of the shape head (class) plus that of the volume head (volume bin).

AdamW at the authors' learning rate and batch size, optional cosine decay, autocast on CUDA (fp16
with a gradient scaler, as the authors, or bf16 without one; ``autocast_dtype``). With ``preload``
the training split sits in device memory (:class:`learn.dataset.resident.ResidentSplit`); the data order
is :func:`learn.dataset.resident.epoch_batches` either way, and a step waits for the device only at the
epoch's end. The parts of a run (:func:`prepare_run`, :func:`train_step`, :class:`RunProgress`)
are the ones :mod:`learn.classifiers.train_group` interleaves for several runs in one process. After each epoch the validation split's balanced accuracy (mean over view
counts of the accuracy over all subsets) selects the best weights; the test split is evaluated
once, at the end, with those weights rounded to the saved precision. For IMVP the Bayes net's CPTs
are then fitted from the predictions on ``cpt_split``.

Beside the checkpoint ``NAME.pt`` the run writes ``NAME.json`` (sidecar), ``NAME.train-log.csv``
(one row per epoch) and ``NAME.train-curve.png``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import math
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from torch.utils.data.sampler import Sampler

from sonarsim.core.atomic import atomic_write_text, written_together
from sonarsim.core.provenance import provenance_record

from learn.dataset.augment import SonarRandAugment, SubsetPlan
from learn.classifiers.checkpoint import device_description, finite_loss, round_to_saved_precision, save_checkpoint
from learn.core.config import GRAPH_KINDS, ModelKind, TrainConfig, config_to_dict
from learn.dataset.store import ViewStack, ViewStackDataset, open_store, read_store_info, split_indices
from learn.classifiers.encoder import count_parameters, load_encoder_weights
from learn.core.errors import DatasetError
from learn.classifiers.evaluate import EncodedSplit, balanced_accuracy, classify_subsets, encode_dataset
from learn.classifiers.factory import build_model
from learn.classifiers.interface import MultiViewClassifier
from learn.core.plots import plot_training_curve, png_if_drawable
from learn.core.runtime import resolve_device, seed_everything
from learn.dataset.resident import ResidentSplit, epoch_batches
from learn.classifiers.resume import load_training_state, resume_path, save_training_state
from learn.core.stopping import PlateauStopper

__all__ = ["RunProgress", "RunSetup", "SharedSplits", "balanced_class_weights", "batch_loss", "epoch_stacks",
           "load_splits", "prepare_run", "train", "train_step"]


def batch_loss(model: MultiViewClassifier, stack: ViewStack, features: torch.Tensor,
               plan: SubsetPlan | None, *, shuffle_order: bool = True,
               generator: torch.Generator | None = None, class_weight: torch.Tensor | None = None) -> torch.Tensor:
    """Training loss of one batch from its encoded views.

    Args:
        model: the classifier being trained.
        stack: the batch (labels, angles, volume bins on the features' device).
        features: [B, K, F] encoder features of the (augmented) views.
        plan: subset plan (graph models only).
        shuffle_order: random capture order per subset (graph models).
        generator: random source for the capture order.
        class_weight: float [C] weight of each class's losses (:func:`balanced_class_weights`), or
            None for all 1.

    Returns:
        Scalar float32 loss.
    """
    target_count, view_count, _ = features.shape
    kind = model.config.kind
    labels = stack.label
    weight = None if class_weight is None else class_weight.to(features.device)
    if kind in GRAPH_KINDS:
        expanded = plan.expand(target_count, features.device, shuffle_order=shuffle_order, generator=generator)
        flat = features.reshape(target_count * view_count, -1)
        logits = model.classify_features(flat[expanded.node_view], stack.angles_rad.reshape(-1)[expanded.node_view],
                                         expanded.batch, expanded.graph_count)
        graph_labels = labels[expanded.graph_target]
        losses = F.cross_entropy(logits, graph_labels, reduction="none") * expanded.graph_weight
        return (losses if weight is None else losses * weight[graph_labels]).sum()
    view_labels = labels.repeat_interleave(view_count)
    flat = features.reshape(target_count * view_count, -1).float()
    reduction = "mean" if weight is None else "none"

    def reduce(losses):  # the plain mean, or the mean of the class-weighted losses
        return losses if weight is None else (losses * weight[view_labels]).mean()

    if kind == ModelKind.SV:
        return reduce(F.cross_entropy(model.view_logits(flat), view_labels, reduction=reduction))
    shape_logits, volume_logits = model.view_heads(flat)
    volume_labels = stack.volume_bin.repeat_interleave(view_count)
    return (reduce(F.cross_entropy(shape_logits, view_labels, reduction=reduction))
            + reduce(F.cross_entropy(volume_logits, volume_labels, reduction=reduction)))


def balanced_class_weights(labels: np.ndarray, class_count: int) -> torch.Tensor:
    """Weight N / (C n_c) of each class c, n_c its count among the N labels: float32 [C].

    Every class then carries the same total weight and, with every class present, the mean weight
    over the labels is 1, so the loss keeps its scale. A class absent from the labels gets weight 0
    (it has no losses).
    """
    counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=class_count).astype(np.float64)
    weights = np.where(counts > 0, counts.sum() / (class_count * np.maximum(counts, 1.0)), 0.0)
    return torch.tensor(weights, dtype=torch.float32)


class CosineDecay:
    """Learning-rate factor 0.5 (1 + cos(pi min(step, total) / total)) of optimiser step ``step``.

    An object rather than a lambda so that the scheduler's state (a resume file) keeps
    ``total_steps``, which :meth:`RunProgress.end_epoch` may cut to fit a time limit.
    """

    def __init__(self, total_steps: int) -> None:
        self.total_steps = int(total_steps)

    def __call__(self, step: int) -> float:
        return 0.5 * (1.0 + math.cos(math.pi * min(step, self.total_steps) / self.total_steps))


def _to_device(stack: ViewStack, device: torch.device) -> ViewStack:
    non_blocking = device.type == "cuda"
    return ViewStack(*(t.to(device, non_blocking=non_blocking) for t in stack))


class _FixedBatches(Sampler):
    """A DataLoader batch sampler over precomputed batches (the lazy path of :func:`epoch_stacks`)."""

    def __init__(self, batches: list[torch.Tensor]) -> None:
        self.batches = batches

    def __iter__(self):
        return (batch.tolist() for batch in self.batches)

    def __len__(self) -> int:
        return len(self.batches)


def _encode_split(model: MultiViewClassifier, dataset: ViewStackDataset, resident: ResidentSplit | None,
                  device: torch.device, batch_size: int) -> EncodedSplit:
    """:func:`learn.classifiers.evaluate.encode_dataset`'s result, read from device memory when the split is resident
    (the same batches, so the same features)."""
    if resident is None:
        return encode_dataset(model, dataset, device=device, batch_size=batch_size)
    was_training = model.training
    model.eval()
    features = []
    with torch.no_grad():
        for positions in torch.arange(len(resident)).split(batch_size):
            stack = resident.batch(positions)
            target_count, view_count = stack.images.shape[:2]
            features.append(model.encode(stack.images.flatten(0, 1)).float().view(target_count, view_count, -1))
    model.train(was_training)
    return EncodedSplit(torch.cat(features).cpu(), resident.angles_rad.cpu(), resident.label.cpu(), resident.index.cpu())


def _validation_accuracy(model: MultiViewClassifier, dataset: ViewStackDataset, plan: SubsetPlan,
                         device: torch.device, batch_size: int, resident: ResidentSplit | None = None) -> float:
    encoded = _encode_split(model, dataset, resident, device, batch_size)
    probs = classify_subsets(model, encoded.features, encoded.angles_rad, plan.subsets, device=device)
    return balanced_accuracy(probs, encoded.labels.numpy(), plan.subsets)


def _fit_imvp_bayes_net(model: MultiViewClassifier, dataset: ViewStackDataset, device: torch.device,
                        batch_size: int) -> None:
    from learn.classifiers.imvp import IMVPBayesNet

    encoded = encode_dataset(model, dataset, device=device, batch_size=batch_size)
    target_count, view_count, _ = encoded.features.shape
    with torch.no_grad():
        shape_obs, volume_obs = model.observations(encoded.features.reshape(target_count * view_count, -1).to(device))
    config = model.config
    net = IMVPBayesNet.fit(
        classes=np.repeat(dataset.labels, view_count),
        volume_bins=np.repeat(dataset.volume_bins, view_count),
        aspect_bins=dataset.aspect_bins.reshape(-1),
        shape_obs=shape_obs.cpu().numpy(),
        volume_obs=volume_obs.cpu().numpy(),
        class_count=config.class_count,
        volume_bin_count=config.volume_bin_count,
        aspect_bin_count=config.aspect_bins,
        view_count=config.view_count,
        prior_count=config.bayes_prior_count,
    )
    model.set_bayes_net(net)


def _write_log(rows: list[dict[str, Any]], path: Path) -> None:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, text.getvalue())


_RESUMED = ("rows", "best_epoch", "best_state", "stopper", "epoch_budget")
"""What the training loop keeps in a resume file beside the modules' states."""


def _restore(cfg: TrainConfig, out_path: Path, modules: dict[str, Any],
             generator: torch.Generator) -> dict[str, Any] | None:
    """The state of an interrupted run (:mod:`learn.classifiers.resume`), with ``started`` moved back by its time."""
    from tqdm import tqdm

    if not cfg.resume:
        return None
    restored = load_training_state(resume_path(out_path), config=config_to_dict(cfg), modules=modules,
                                   generator=generator)
    if restored is not None:
        restored["started"] = time.time() - restored["elapsed_s"]
        tqdm.write(f"resuming after epoch {restored['epoch']} from {resume_path(out_path)}")
    return restored


class SharedSplits(NamedTuple):
    """The splits a run reads, loaded once (:func:`load_splits`) and shared by runs of the same data."""

    info: Any
    """the store's :class:`learn.dataset.store.StoreInfo`"""
    train_set: ViewStackDataset
    val_set: ViewStackDataset
    resident: ResidentSplit | None
    """the training split in device memory (``cfg.preload``), or None to read it per batch"""
    resident_val: ResidentSplit | None
    """the validation split in device memory (``cfg.preload``), or None"""


class RunSetup(NamedTuple):
    """What one classifier run trains with (:func:`prepare_run`)."""

    cfg: TrainConfig
    """the run, with the store's view and class counts in its model config"""
    info: Any
    device: torch.device
    generator: torch.Generator
    use_amp: bool
    model: MultiViewClassifier
    plan: SubsetPlan
    augment: SonarRandAugment
    optimizer: torch.optim.Optimizer
    resident: ResidentSplit | None
    """the training split in device memory, or None (batches read from ``train_set``)"""
    resident_val: ResidentSplit | None
    """the validation split in device memory, or None"""
    steps_per_epoch: int
    scheduler: Any
    scaler: Any
    train_set: ViewStackDataset
    val_set: ViewStackDataset
    class_weight: torch.Tensor | None
    """per-class loss weights (``cfg.class_balanced_loss``), or None"""


def _split_set(cfg: TrainConfig, split: str, preload: bool, *, training: bool = False) -> ViewStackDataset:
    """A split's targets; the one learnt from (``training``) cut to ``cfg.train_targets``."""
    return ViewStackDataset(cfg.data_path, split, preload=preload, max_targets=cfg.max_targets,
                            volume_bin_edges_m3=cfg.model.volume_bin_edges_m3, aspect_bin_count=cfg.model.aspect_bins,
                            subset_targets=cfg.train_targets if training else None, subset_seed=cfg.train_subset_seed)


def load_splits(cfg: TrainConfig) -> SharedSplits:
    """Read the store's train (cut to ``cfg.train_targets``) and val splits, both copied to
    ``cfg.device`` when ``cfg.preload``.

    Aspect bins are K per view with yaw and 0 without, whatever the model kind, so one load serves
    runs of every kind with the same data fields (:func:`learn.classifiers.train_group.train_group` checks them).
    """
    info = read_store_info(cfg.data_path)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, aspect_bins=info.view_count))
    train_set = _split_set(cfg, cfg.train_split, cfg.preload, training=True)
    val_set = _split_set(cfg, "val", cfg.preload)
    device = resolve_device(cfg.device)
    resident = ResidentSplit(train_set, device) if cfg.preload else None
    resident_val = ResidentSplit(val_set, device) if cfg.preload else None
    return SharedSplits(info, train_set, val_set, resident, resident_val)


def _autocast_dtype(cfg: TrainConfig) -> torch.dtype:
    return torch.bfloat16 if cfg.autocast_dtype == "bfloat16" else torch.float16


def prepare_run(cfg: TrainConfig, splits: SharedSplits | None = None) -> RunSetup:
    """Seed, read the store (or take ``splits``), build the model, optimiser and schedule.

    Args:
        cfg: the run.
        splits: the store's splits loaded for the same data fields (:func:`load_splits`), or None
            to load them here. The global random state after this call is the run's own.
    """
    device = resolve_device(cfg.device)
    generator = seed_everything(cfg.seed)
    use_amp = cfg.mixed_precision and device.type == "cuda"
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True

    info = read_store_info(cfg.data_path) if splits is None else splits.info
    if cfg.model.kind == ModelKind.IMVP and not info.has_volume:
        raise DatasetError(f"dataset store {cfg.data_path} has no volume_m3 array, which IMVP needs")
    # Without yaw the aspect of a view is unknown: IMVP's Bayes net then has no aspect variable.
    aspect_bins = info.view_count if info.has_yaw or cfg.model.kind != ModelKind.IMVP else 1
    model_cfg = dataclasses.replace(cfg.model, view_count=info.view_count, class_count=len(info.class_names),
                                    aspect_bins=aspect_bins)
    cfg = dataclasses.replace(cfg, model=model_cfg)
    if splits is None:
        splits = load_splits(cfg)
    train_set, val_set, resident = splits.train_set, splits.val_set, splits.resident

    model = build_model(model_cfg)
    if cfg.encoder_weights:
        load_encoder_weights(model.encoder, cfg.encoder_weights)
    model.to(device)
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    plan = SubsetPlan(model_cfg.view_count)
    augment = SonarRandAugment(cfg.augment)
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(len(train_set) / cfg.batch_size)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, CosineDecay(cfg.epochs * steps_per_epoch) if cfg.cosine_schedule else (lambda step: 1.0))
    # a gradient scaler for fp16 only: bf16 has float32's exponent range
    scaler = torch.amp.GradScaler(device.type, enabled=use_amp and _autocast_dtype(cfg) == torch.float16)
    class_weight = balanced_class_weights(train_set.labels, model_cfg.class_count) if cfg.class_balanced_loss else None
    return RunSetup(cfg, info, device, generator, use_amp, model, plan, augment, optimizer, resident,
                    splits.resident_val, steps_per_epoch,
                    scheduler, scaler, train_set, val_set, class_weight)


def epoch_stacks(run: RunSetup):
    """One epoch's batches on the run's device, in the order of :func:`learn.dataset.resident.epoch_batches`.

    The order is drawn from the run's generator when this generator starts.
    """
    batches = epoch_batches(len(run.train_set), run.cfg.batch_size, run.generator)
    if run.resident is not None:
        for positions in batches:
            yield run.resident.batch(positions)
        return
    # the worker base seed comes from a generator of its own, so the run's order is the resident path's
    loader = DataLoader(run.train_set, batch_sampler=_FixedBatches(batches), num_workers=run.cfg.workers,
                        pin_memory=run.device.type == "cuda", generator=torch.Generator().manual_seed(run.cfg.seed))
    for stack in loader:
        yield _to_device(stack, run.device)


def train_step(run: RunSetup, stack: ViewStack) -> torch.Tensor:
    """One optimiser step on one batch (on the run's device); returns the batch's summed loss per
    target, float64 [] on the device, without waiting for it."""
    cfg, model, device = run.cfg, run.model, run.device
    target_count, view_count = stack.images.shape[:2]
    with torch.no_grad():
        images = run.augment(stack.images.flatten(0, 1))
    if cfg.channels_last:
        images = images.contiguous(memory_format=torch.channels_last)
    with torch.autocast(device_type=device.type, dtype=_autocast_dtype(cfg), enabled=run.use_amp):
        features = model.encode(images).view(target_count, view_count, -1)
    loss = batch_loss(model, stack, features.float(), run.plan, shuffle_order=cfg.shuffle_capture_order,
                      generator=run.generator, class_weight=run.class_weight)
    run.optimizer.zero_grad(set_to_none=True)
    run.scaler.scale(loss).backward()
    if cfg.grad_clip_norm > 0:
        run.scaler.unscale_(run.optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip_norm)
    run.scaler.step(run.optimizer)
    run.scaler.update()
    run.scheduler.step()
    return loss.detach().double() * target_count


def _train_epoch(run: RunSetup, epoch: int) -> float:
    """One pass over the training split; returns the mean loss per target.

    Raises:
        CheckpointError: the loss is not finite (training diverged; nothing is saved).
    """
    from tqdm import tqdm

    run.model.train()
    loss_sum = torch.zeros((), dtype=torch.float64, device=run.device)
    for stack in tqdm(epoch_stacks(run), total=run.steps_per_epoch, desc=f"epoch {epoch}/{run.cfg.epochs}",
                      disable=not run.cfg.progress, leave=False):
        loss_sum += train_step(run, stack)
    return finite_loss(float(loss_sum), f"epoch {epoch}") / len(run.train_set)


class RunProgress:
    """The epochs of one run so far: log rows, best epoch and weights, early stopping, resumption.

    Built after :func:`prepare_run`; restores an interrupted run (``cfg.resume``) and then, per
    epoch, :meth:`end_epoch` validates, logs and decides whether the run goes on.
    """

    def __init__(self, run: RunSetup) -> None:
        from tqdm import tqdm

        cfg, model, model_cfg = run.cfg, run.model, run.cfg.model
        self.run = run
        self.out_path = Path(cfg.out_path)
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_path = self.out_path.with_name(self.out_path.stem + ".train-log.csv")
        tqdm.write(f"training {model_cfg.kind.value} on {device_description(run.device)}: "
                   f"{len(run.train_set)} train / {len(run.val_set)} val targets, {run.info.view_count} views, "
                   f"encoder {model_cfg.encoder.arch.value} ({count_parameters(model.encoder):,} parameters), "
                   f"{cfg.epochs} epochs of {run.steps_per_epoch} steps")
        self.rows: list[dict[str, Any]] = []
        self.best_epoch, self.best_state, self.stop_reason = 0, None, "budget"
        self.stopper = PlateauStopper(cfg.patience_epochs, cfg.min_delta, cfg.min_epochs)
        self.modules = {"model": model, "optimizer": run.optimizer, "scheduler": run.scheduler, "scaler": run.scaler}
        restored = _restore(cfg, self.out_path, self.modules, run.generator)
        self.epoch_budget = cfg.epochs
        """the epochs this run may take: ``cfg.epochs``, or fewer once fitted to the time limit"""
        if restored is not None:
            extra = {"epoch_budget": cfg.epochs, **restored["extra"]}
            self.rows, self.best_epoch, self.best_state, stopper, self.epoch_budget = (extra[k] for k in _RESUMED)
            self.stopper = PlateauStopper.from_state(stopper)
        self.epoch, self.started = (0, time.time()) if restored is None else (restored["epoch"], restored["started"])
        """the last epoch run, and the run's start [s since the epoch], moved back by a resumed run's time"""
        self.epoch_start = time.time()
        self.done = self.epoch >= self.epoch_budget

    _FIT_AFTER_EPOCHS = 2
    """epochs timed before the budget is fitted to the time limit (the first includes warm-up)"""

    def _fit_budget(self) -> None:
        """Cut the epoch budget to the epochs run plus what the rest of the time limit holds at the
        last epoch's rate, and the cosine decay to that budget (``cfg.fit_schedule_to_time_limit``);
        once, after epoch 2. The last epoch's rate, not the mean so far: the first epoch carries the
        warm-up (kernel selection, the first batches' allocations)."""
        from tqdm import tqdm

        run, cfg = self.run, self.run.cfg
        schedule = run.scheduler.lr_lambdas[0]
        if (self.epoch != self._FIT_AFTER_EPOCHS or cfg.time_limit_s is None or not cfg.fit_schedule_to_time_limit
                or not isinstance(schedule, CosineDecay)):
            return
        seconds_per_epoch = max(float(self.rows[-1]["seconds"]), 1e-3)
        remaining_s = cfg.time_limit_s - (time.time() - self.started)
        fitted = max(self.epoch + 1, self.epoch + int(remaining_s / seconds_per_epoch))
        if fitted < self.epoch_budget:
            self.epoch_budget = fitted
            schedule.total_steps = fitted * run.steps_per_epoch
            tqdm.write(f"{cfg.model.kind.value} seed {cfg.seed}: {seconds_per_epoch:.1f} s an epoch, so the time "
                       f"limit of {cfg.time_limit_s:g} s holds {fitted} epochs: the learning rate now decays over those")

    def end_epoch(self, train_loss: float) -> bool:
        """Validate and log the epoch just trained (``self.epoch + 1``); True when the run has ended."""
        from tqdm import tqdm

        run, cfg = self.run, self.run.cfg
        self.epoch += 1
        epoch = self.epoch
        val_accuracy = _validation_accuracy(run.model, run.val_set, run.plan, run.device, cfg.eval_batch_size,
                                            run.resident_val)
        self.rows.append({"epoch": epoch, "train_loss": round(train_loss, 6), "val_accuracy": round(val_accuracy, 6),
                          "lr": run.optimizer.param_groups[0]["lr"], "seconds": round(time.time() - self.epoch_start, 2)})
        improved = self.stopper.update(val_accuracy)
        if improved:
            self.best_epoch = epoch
            self.best_state = copy.deepcopy({k: v.detach().cpu() for k, v in run.model.state_dict().items()})
        tqdm.write(f"{cfg.model.kind.value} seed {cfg.seed} epoch {epoch:3d}: train loss {train_loss:.4f}, "
                   f"val balanced accuracy {val_accuracy:.4f}" + (" (best)" if improved else ""))
        _write_log(self.rows, self.log_path)
        self._fit_budget()
        self.done = epoch >= self.epoch_budget
        if self.done and epoch < cfg.epochs:
            self.stop_reason = "time_limit"
        if self.stopper.plateaued and epoch < self.epoch_budget:
            self.stop_reason, self.done = "plateau", True
            tqdm.write(f"validation plateau: no rise > {cfg.min_delta:g} for {cfg.patience_epochs} epochs "
                       f"after epoch {epoch} (best {self.best_epoch})")
        elif cfg.time_limit_s is not None and time.time() - self.started > cfg.time_limit_s and not self.done:
            self.stop_reason, self.done = "time_limit", True
            tqdm.write(f"time limit of {cfg.time_limit_s:g} s reached after epoch {epoch} of {cfg.epochs}")
        elif cfg.resume:  # the last epoch's state too: finish() removes it once the checkpoint is written
            save_training_state(resume_path(self.out_path), config=config_to_dict(cfg), epoch=epoch,
                                generator=run.generator, elapsed_s=time.time() - self.started, modules=self.modules,
                                extra=dict(zip(_RESUMED, (self.rows, self.best_epoch, self.best_state,
                                                          self.stopper.state(), self.epoch_budget))))
        self.epoch_start = time.time()
        return self.done

    def finish(self) -> Path:
        """Load the best weights and write the checkpoint, sidecar and curve (:func:`_finish`)."""
        self.run.model.load_state_dict(self.best_state)
        history = {"epochs_run": len(self.rows), "best_epoch": self.best_epoch, "stop_reason": self.stop_reason,
                   "epoch_budget": self.epoch_budget, "started": self.started}
        return _finish(self.run, self.rows, history, self.out_path)


def train(cfg: TrainConfig) -> Path:
    """Train one classifier and write its checkpoint, sidecar, log and curve.

    Args:
        cfg: the run; ``cfg.model.view_count`` and ``class_count`` are replaced by the store's.

    Returns:
        The checkpoint weights path.
    """
    run = prepare_run(cfg)
    progress = RunProgress(run)
    while not progress.done:
        progress.end_epoch(_train_epoch(run, progress.epoch + 1))
    return progress.finish()


def _finish(run: RunSetup, rows: list[dict[str, Any]], history: dict[str, Any], out_path: Path) -> Path:
    """Curve, IMVP's Bayes net, the final val and test accuracies, then checkpoint and sidecar."""
    cfg, model, model_cfg, device = run.cfg, run.model, run.cfg.model, run.device
    curve_path = out_path.with_name(out_path.stem + ".train-curve.png")
    # the weights, their sidecar and the curve appear together (sonarsim.core.atomic.written_together)
    with written_together(out_path, png_if_drawable(curve_path)) as (staged_path, staged_curve):
        if staged_curve:
            plot_training_curve(rows, history["best_epoch"], f"{model_cfg.kind.value}, seed {cfg.seed}", staged_curve)
        save_checkpoint(model, staged_path, provenance=_final_provenance(run, history, out_path, curve_path),
                        dtype=cfg.save_dtype)
    resume_path(out_path).unlink(missing_ok=True)
    return out_path


def _final_provenance(run: RunSetup, history: dict[str, Any], out_path: Path, curve_path: Path) -> dict[str, Any]:
    """IMVP's Bayes net, the final val and test accuracies, and the sidecar's provenance."""
    from tqdm import tqdm

    cfg, model, model_cfg, device = run.cfg, run.model, run.cfg.model, run.device
    if model_cfg.kind == ModelKind.IMVP:
        cpt_set = run.train_set if cfg.cpt_split == "train" else run.val_set
        _fit_imvp_bayes_net(model, cpt_set, device, cfg.eval_batch_size)
    val_accuracy_fp32 = _validation_accuracy(model, run.val_set, run.plan, device, cfg.eval_batch_size, run.resident_val)
    round_to_saved_precision(model, cfg.save_dtype)
    val_accuracy = _validation_accuracy(model, run.val_set, run.plan, device, cfg.eval_batch_size, run.resident_val)
    test_count = len(split_indices(open_store(cfg.data_path), "test"))  # the split array only
    test_count = min(test_count, cfg.max_targets or test_count)
    test_accuracy = None  # cfg.evaluate_test off: the test split is not read (pre-registered studies)
    if cfg.evaluate_test:
        test_accuracy = _validation_accuracy(model, _split_set(cfg, "test", False), run.plan, device, cfg.eval_batch_size)
    tqdm.write(f"best epoch {history['best_epoch']}: val balanced accuracy {val_accuracy:.4f} "
               f"({cfg.save_dtype}; {val_accuracy_fp32:.4f} at float32), test "
               + (f"{test_accuracy:.4f}" if test_accuracy is not None else "not read"))
    info = run.info
    provenance = {
        "training_config": config_to_dict(cfg),
        "dataset": {
            "path": str(cfg.data_path),
            "target_count": info.target_count,
            "view_count": info.view_count,
            "image_shape": list(info.image_shape),
            "class_names": list(info.class_names),
            "split_sizes": {"train": len(run.train_set), "val": len(run.val_set), "test": test_count},
            "train_split": cfg.train_split,
            "seed": info.attrs.get("seed"),
            "version": info.attrs.get("version"),
            "commit": info.attrs.get("commit"),
            "config": info.attrs.get("config"),
        },
        "seed": cfg.seed,
        **provenance_record(device=device_description(device), argv=sys.argv),
        "torch_version": torch.__version__,
        "mixed_precision": run.use_amp,
        "epochs": cfg.epochs,
        "epochs_run": history["epochs_run"],
        "epoch_budget": history["epoch_budget"],
        "best_epoch": history["best_epoch"],
        "stop_reason": history["stop_reason"],
        "early_stopping": {"patience_epochs": cfg.patience_epochs, "min_delta": cfg.min_delta,
                           "min_epochs": cfg.min_epochs,
                           "metric": "val balanced accuracy"},
        "training_seconds": round(time.time() - history["started"], 1),
        "metric": "balanced accuracy: mean over view counts 1..K of the accuracy over all subsets of that size",
        "val_accuracy": val_accuracy,
        "val_accuracy_float32": val_accuracy_fp32,
        "test_accuracy": test_accuracy,
        "parameter_count": {"encoder": count_parameters(model.encoder), "total": count_parameters(model)},
        "feature_dim": model.feature_dim,
        "train_log": out_path.with_name(out_path.stem + ".train-log.csv").name,
        "train_curve": curve_path.name,
    }
    return provenance
