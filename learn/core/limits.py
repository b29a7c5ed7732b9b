"""Up-front size checks of training jobs: refuse, with the estimate, a run that cannot end within a
week (``sonarsim.core.limits.MAX_DAYS``) even at an optimistic rate.

The rates are above any measured here: the shipped classifiers trained at about 960 views per
second each while 15 runs shared one H100 (``assets/README.md``), and V-QF ran 3.5 M environment
steps in 280 s on one H200 (12,500 steps/s).
"""

from __future__ import annotations

from sonarsim.core.limits import CPU_VIEWS_PER_S, GPU_VIEWS_PER_S, MAX_DAYS, JobEstimate, available_memory_bytes

from learn.core.config import EncoderArch, EncoderConfig
from sonarsim.core.errors import ConfigError

__all__ = ["check_bootstrap", "check_diagnostic_job", "check_model_memory", "check_policy_job", "check_policy_steps",
           "check_policy_store_job", "check_training_size",
           "encoder_parameter_count"]

TRAIN_VIEWS_PER_S = 20_000.0
"""Optimistic classifier training rate: views through encoder forward and backward per second."""
POLICY_STEPS_PER_S = 100_000.0
"""Optimistic V-QF rate: environment steps (with their gradient updates) per second."""
TRAIN_SPLIT_FRACTION = 0.7
"""Share of a store's targets in its training split (sonarsim's 70/10/20 split)."""
RESNET50_PARAMETERS = 23_500_000
"""Parameters of torchvision's ResNet-50 without its classifier."""


def _refuse_if_too_long(duration_s: float, what: str, fix: str) -> float:
    if duration_s > MAX_DAYS * 86400:
        estimate = JobEstimate(memory_bytes=0.0, disk_bytes=0.0, duration_s=duration_s).describe().split(", ")[-1]
        raise ConfigError(f"{what} needs at least {estimate} at an optimistic rate, over the {MAX_DAYS:g}-day limit: {fix}")
    return duration_s


DIAGNOSTIC_BYTES_PER_OUTCOME = 8
"""Bytes the diagnostic keeps per classified view or pair (correctness and the class posterior's
index, at least): the estimate is a lower bound."""


def check_training_size(*, epochs: int, target_count: int, view_count: int) -> float:
    """Refuse ``--epochs`` over a store that no machine trains through within a week.

    Args:
        epochs: passes over the training split.
        target_count: targets in the store (or ``--max-targets``), of which 70% train.
        view_count: views per target.

    Returns:
        The optimistic training time [s].
    """
    views = float(epochs) * target_count * TRAIN_SPLIT_FRACTION * view_count
    return _refuse_if_too_long(views / TRAIN_VIEWS_PER_S, f"--epochs {epochs} over {target_count} targets x {view_count} views",
                               "use fewer epochs (or --time-limit)")


def check_diagnostic_job(*, target_count: int, view_count: int, draws: int, device_kind: str) -> float:
    """Refuse a diagnostic (``learn diagnose``) that renders more views than a week allows, or whose
    correctness arrays exceed this machine's memory; returns the optimistic time [s].

    Args:
        target_count: targets of the split (or ``--max-targets``).
        view_count: headings K per target.
        draws: speckle-and-motion draws per heading.
        device_kind: ``cpu`` or ``cuda`` (the renderer's rate, ``sonarsim.core.limits``).
    """
    views = float(target_count) * view_count * draws
    memory = views * (view_count + 1) * DIAGNOSTIC_BYTES_PER_OUTCOME  # single views and ordered pairs
    if memory > available_memory_bytes():
        raise ConfigError(f"draws {draws} over {target_count} targets x {view_count} headings needs at least "
                          f"{JobEstimate(memory, 0.0, 0.0).describe().split(', ')[0]}; lower draws or set max_targets", fields=('draws', 'max_targets'))
    rate = GPU_VIEWS_PER_S if device_kind == "cuda" else CPU_VIEWS_PER_S
    return _refuse_if_too_long(views / rate, f"--draws {draws} over {target_count} targets x {view_count} headings",
                               "use fewer draws or --max-targets")


def check_policy_store_job(*, target_count: int, view_count: int, tables: int, device_kind: str) -> float:
    """Refuse a policy store (``learn policy-features``) that renders more views than a week allows,
    or whose feature tables cannot fit this machine's memory; returns the optimistic time [s].

    Args:
        target_count: targets of the policy store.
        view_count: headings K per target.
        tables: classifiers encoding every view (one table each).
        device_kind: ``cpu`` or ``cuda`` (the renderer's rate, ``sonarsim.core.limits``).
    """
    views = float(target_count) * view_count
    memory = views * tables * POLICY_STORE_BYTES_PER_VIEW
    if memory > available_memory_bytes():
        raise ConfigError(f"target_count {target_count} of the policy store x {view_count} views x {tables} tables need at least "
                          f"{JobEstimate(memory, 0.0, 0.0).describe().split(', ')[0]}; use fewer targets")
    rate = GPU_VIEWS_PER_S if device_kind == "cuda" else CPU_VIEWS_PER_S
    return _refuse_if_too_long(views / rate, f"target_count {target_count} of the policy store x {view_count} views",
                               "use fewer targets")


POLICY_STORE_BYTES_PER_VIEW = 64
"""Bytes a policy store's table keeps per view at least (float16 features of a 32-wide encoder):
the estimate is a lower bound."""


def check_policy_steps(steps: int, what: str | None = None) -> float:
    """Refuse a V-QF run of ``steps`` environment steps that no machine runs within a week; returns
    the optimistic time [s]. ``what`` names the flag that planned them (default ``--steps STEPS``)."""
    return _refuse_if_too_long(float(steps) / POLICY_STEPS_PER_S, what or f"--steps {steps}",
                               "use fewer steps (the paper used about 3.5 M) or --time-limit")


def encoder_parameter_count(encoder: EncoderConfig) -> int:
    """Convolution weights of the encoder (``learn.classifiers.encoder``), counted without building it: the 5x5
    stem, then per stage two 3x3 convolutions per BasicBlock and a 1x1 downsample where the width
    changes (batch norms and biases left out, so the count is a lower bound)."""
    if encoder.arch != EncoderArch.COMPACT:
        return RESNET50_PARAMETERS
    widths = encoder.stage_widths
    count = 25 * widths[0]
    in_width = widths[0]
    for stage, (width, blocks) in enumerate(zip(widths, encoder.stage_blocks)):
        count += 9 * in_width * width + 9 * width * width + 18 * width * width * (blocks - 1)
        if stage > 0 or in_width != width:
            count += in_width * width
        in_width = width
    return count


def check_model_memory(encoder: EncoderConfig, *, batch_views: int, image_shape: tuple[int, int], device: str,
                       augment_ops: int = 0) -> float:
    """Refuse an encoder that this machine cannot hold while training, before it is built.

    The weights are made on the host first (float32, 4 bytes each); on the training device their
    gradients and two Adam moments join them (16 bytes per weight), with the stem's output of one
    batch (``batch_views`` views of ``image_shape`` pixels, after the stem's stride) and
    RandAugment's op indices (int64 [batch_views, ops]). On CUDA the device's free memory counts.

    Args:
        encoder: the encoder config (``stage_widths``, ``stage_blocks``).
        batch_views: views per batch (batch size x views per target).
        image_shape: (H, W) of a view [px].
        device: torch device name (``cpu``, ``cuda``, ``cuda:N``).
        augment_ops: RandAugment operations per view.

    Returns:
        The estimate of the training device's memory [B].

    Raises:
        ConfigError: one line naming ``encoder.stage_widths``, the estimate and the memory available.
    """
    parameters = float(encoder_parameter_count(encoder))
    training = parameters * 16.0 + 8.0 * batch_views * max(augment_ops, 0)
    if encoder.arch == EncoderArch.COMPACT:
        stride = encoder.stem_stride
        pixels = -(-image_shape[0] // stride) * -(-image_shape[1] // stride)
        training += 4.0 * batch_views * encoder.stage_widths[0] * pixels
    sizes = (f"encoder stage_widths {','.join(map(str, encoder.stage_widths))} x stage_blocks "
             f"{','.join(map(str, encoder.stage_blocks))} ({parameters:,.0f} weights), batch_views {batch_views}, "
             f"augment num_ops {augment_ops}")
    on_cpu = str(device).startswith("cpu")
    checks = [(training if on_cpu else parameters * 4.0, available_memory_bytes(), "this machine has")]
    if not on_cpu:
        checks.append((training, _device_memory_bytes(device), f"{device} has"))
    for need, available, where in checks:
        if need > available:
            raise ConfigError(f"{sizes} need at least {_memory(need)} of memory to train on {device}; {where} "
                              f"{_memory(available)} available: narrower or fewer stages, a smaller batch or fewer "
                              "augment ops")
    return training


def _memory(value_bytes: float) -> str:
    """``value_bytes`` in readable units (``JobEstimate.describe``'s)."""
    return JobEstimate(value_bytes, 0.0, 0.0).describe().split(", ")[0].removeprefix("memory ")


POLICY_UPDATES_PER_S = 10_000.0
"""Optimistic V-QF rate of gradient updates per second (about 400 measured at batch 1,024 on an H200)."""
REPLAY_BYTES_PER_TRANSITION = 6 + 2
"""Replay memory per transition and view slot at least: target (int32) and rotation (int16), plus one
int16 slot per view (``learn.rl.replay``)."""


def _device_memory_bytes(device: str) -> float:
    """Free memory [B] of the device a tensor would live on: the host's for ``cpu``, the GPU's for CUDA."""
    if str(device).startswith("cuda"):
        import torch

        return float(torch.cuda.mem_get_info(torch.device(device))[0])
    return available_memory_bytes()


def check_policy_job(cfg, *, view_count: int = 1) -> JobEstimate:
    """Refuse a V-QF run (``learn.rl.dqn.DQNConfig``) whose replay buffer, environments and Q-network cannot
    fit its device, or whose gradient updates alone take over :data:`MAX_DAYS` (unless it has a time limit).

    Memory at least: ``buffer_size`` transitions, ``env_count`` environments (slots, masks and
    counters), and the online and target Q-networks' ``hidden`` x ``hidden`` layer with its gradient
    and two Adam moments, plus one minibatch's hidden activations.

    Args:
        cfg: the DQN config (``buffer_size``, ``env_count``, ``hidden``, ``batch_size``,
            ``updates_per_iteration``, ``device``, ``time_limit_s``).
        view_count: K of the feature tables (1 before they are read: a lower bound).

    Raises:
        ConfigError: one line naming the fields, the estimate and the device's memory.
    """
    hidden = float(cfg.hidden)
    memory = (float(cfg.buffer_size) * (REPLAY_BYTES_PER_TRANSITION + 2 * view_count)
              + float(cfg.env_count) * (9 * view_count + 40) + 5 * 4 * hidden * hidden
              + 4.0 * cfg.batch_size * view_count * hidden)
    updates = float(cfg.iterations) * cfg.updates_per_iteration
    estimate = JobEstimate(memory_bytes=memory, disk_bytes=0.0, duration_s=updates / POLICY_UPDATES_PER_S)
    sizes = (f"buffer_size {cfg.buffer_size}, env_count {cfg.env_count}, hidden {cfg.hidden}, batch_size {cfg.batch_size}, "
             f"updates_per_iteration {cfg.updates_per_iteration}")
    available = _device_memory_bytes(cfg.device)
    if memory > available:
        raise ConfigError(f"{sizes} need at least {estimate.describe()}; {cfg.device} has "
                          f"{JobEstimate(available, 0.0, 0.0).describe().split(', ')[0].removeprefix('memory ')} "
                          "available: a smaller buffer, fewer environments or a narrower network")
    if cfg.time_limit_s is None:
        _refuse_if_too_long(estimate.duration_s, f"{sizes} ({updates:,.0f} gradient updates)",
                            "fewer updates per iteration or steps (or --time-limit)")
    return estimate


BOOTSTRAP_BYTES_PER_RESAMPLE = 8
"""Memory per bootstrap resample: its mean (float64; ``learn.analysis.paired.bootstrap_mean_ci``)."""


def check_bootstrap(resamples: int) -> float:
    """Refuse ``resamples`` bootstrap resamples whose means alone exceed this machine's memory, before
    any model runs; returns the estimate [B].

    Raises:
        ConfigError: one line with the count, the estimate and the memory available.
    """
    memory = float(resamples) * BOOTSTRAP_BYTES_PER_RESAMPLE
    available = available_memory_bytes()
    if memory > available:
        describe = JobEstimate(memory, 0.0, 0.0).describe().split(", ")[0]
        raise ConfigError(f"resamples {resamples} need at least {describe}; this machine has "
                          f"{JobEstimate(available, 0.0, 0.0).describe().split(', ')[0].removeprefix('memory ')} "
                          "available: use fewer (the default is 10,000)")
    return memory
