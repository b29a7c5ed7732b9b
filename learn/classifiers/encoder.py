"""View encoders: ResNets that embed one single-channel sonar view.

Two backbones (:class:`learn.core.config.EncoderArch`):

- ``compact`` (default): a narrow ResNet of basic residual blocks (:class:`BasicBlock`, the layout
  and parameter names of torchvision's, so checkpoints are interchangeable; defined here so that a
  process that never builds a ResNet-50 does not pay torchvision's import). A 5x5
  stride-2 stem without max-pool (sonar highlights and shadows are a few pixels wide), then
  residual stages of ``stage_widths`` channels at strides 1, 2, 2, 2, global average pooling.
  With the default widths (16, 32, 64, 96) it has about 0.5 M parameters (about 1 MB in fp16).
- ``resnet50``: torchvision's ResNet-50, as in the paper, with ``conv1`` taking one channel and
  ``fc`` removed (2048 features). Trained from scratch unless a weights file is given.

The input is linear intensity; :class:`SonarInputNorm` takes it to dB against the noise-equivalent
level (``EncoderConfig.input_transform``; the shipped checkpoints used log1p) and then standardises
each image (removes the gain, which varies with range, seabed and TVG).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from learn.core.config import INPUT_TRANSFORMS, EncoderArch, EncoderConfig
from learn.core.errors import CheckpointError

__all__ = ["CompactResNet", "SonarInputNorm", "ViewEncoder", "count_parameters", "load_encoder_weights"]


class SonarInputNorm(nn.Module):
    """Transform linear sonar intensity, then standardise it per image.

    .. math:: y = (z - \\mathrm{mean}(z)) / (\\mathrm{std}(z) + \\epsilon)

    with z = 10 log10(max(x, 0) + 10^(floor_db / 10)) ('db'), log(1 + max(x, 0)) ('log1p') or
    max(x, 0) ('linear'). In dB a receiver gain is an additive constant, which the standardisation
    removes exactly; shadows (at the noise floor) sit tens of dB below the seabed as an operator
    sees them, where log1p leaves them within a few hundredths of the seabed (docs/physics.md).

    Args:
        transform: 'db', 'log1p' or 'linear' (``learn.core.config.INPUT_TRANSFORMS``).
        floor_db: 'db' only: the noise-equivalent level added before the logarithm [dB re one
            image unit].
        eps: added to the standard deviation so a blank view stays finite.

    Shapes:
        images (V, 1, H, W) -> (V, 1, H, W)
    """

    def __init__(self, transform: str = "db", floor_db: float = -46.0, eps: float = 1e-3) -> None:
        super().__init__()
        if transform not in INPUT_TRANSFORMS:
            raise ValueError(f"transform must be one of {', '.join(INPUT_TRANSFORMS)} (got {transform!r})")
        self.transform = transform
        self.floor = 10.0 ** (floor_db / 10.0)
        self.eps = eps

    def transformed(self, images: torch.Tensor) -> torch.Tensor:
        """z, the transformed intensity before standardisation, float32 like ``images``."""
        z = images.float().clamp_min(0.0)
        if self.transform == "db":
            return 10.0 * torch.log10(z + self.floor)
        if self.transform == "log1p":
            return torch.log1p(z)
        return z

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        z = self.transformed(images)
        mean = z.mean(dim=(-2, -1), keepdim=True)
        std = z.std(dim=(-2, -1), keepdim=True, unbiased=False)
        return (z - mean) / (std + self.eps)


def conv1x1(in_width: int, out_width: int, stride: int = 1) -> nn.Conv2d:
    """1x1 convolution without bias (a residual block's downsampling path)."""
    return nn.Conv2d(in_width, out_width, kernel_size=1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm, added to the block's input (He et al. 2016).

    Args:
        in_width: input channels.
        width: output channels.
        stride: stride of the first convolution.
        downsample: maps the input to the output's shape where they differ (else None).

    Shapes:
        x (V, in_width, H, W) -> (V, width, ceil(H / stride), ceil(W / stride))
    """

    def __init__(self, in_width: int, width: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        # parameter names and creation order as torchvision's BasicBlock: the same state dicts and,
        # from one seed, the same initial weights
        self.conv1 = nn.Conv2d(in_width, width, kernel_size=3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(width, width, kernel_size=3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        out += x if self.downsample is None else self.downsample(x)
        return self.relu(out)


class CompactResNet(nn.Module):
    """Narrow ResNet of :class:`BasicBlock`s for one-channel 120x120 views.

    Args:
        stage_widths: channels of each residual stage.
        stage_blocks: BasicBlocks per stage.
        stem_stride: stride of the 5x5 stem convolution.

    Shapes:
        images (V, 1, H, W) -> features (V, stage_widths[-1])
    """

    def __init__(self, stage_widths: tuple[int, ...], stage_blocks: tuple[int, ...], stem_stride: int = 2):
        super().__init__()
        stem_width = stage_widths[0]
        self.conv1 = nn.Conv2d(1, stem_width, kernel_size=5, stride=stem_stride, padding=2, bias=False)
        self.bn1 = nn.BatchNorm2d(stem_width)
        self.relu = nn.ReLU(inplace=True)
        stages = []
        in_width = stem_width
        for stage, (width, blocks) in enumerate(zip(stage_widths, stage_blocks)):
            stride = 1 if stage == 0 else 2
            stages.append(self._make_stage(in_width, width, blocks, stride))
            in_width = width
        self.stages = nn.Sequential(*stages)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.feature_dim = in_width
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
        # Zero the last BN of every residual branch so each block starts as identity, which
        # trains faster from scratch (Goyal et al. 2017; torchvision's zero_init_residual).
        for module in self.modules():
            if isinstance(module, BasicBlock):
                nn.init.zeros_(module.bn2.weight)

    @staticmethod
    def _make_stage(in_width: int, width: int, blocks: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or in_width != width:
            downsample = nn.Sequential(conv1x1(in_width, width, stride), nn.BatchNorm2d(width))
        layers = [BasicBlock(in_width, width, stride=stride, downsample=downsample)]
        layers += [BasicBlock(width, width) for _ in range(blocks - 1)]
        return nn.Sequential(*layers)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.bn1(self.conv1(images)))
        x = self.stages(x)
        return torch.flatten(self.avgpool(x), 1)


def _resnet50_one_channel() -> tuple[nn.Module, int]:
    from torchvision.models import resnet50

    backbone = resnet50(weights=None)
    backbone.conv1 = nn.Conv2d(1, 64, kernel_size=7, stride=2, padding=3, bias=False)
    nn.init.kaiming_normal_(backbone.conv1.weight, mode="fan_out", nonlinearity="relu")
    feature_dim = backbone.fc.in_features
    backbone.fc = nn.Identity()
    return backbone, feature_dim


class ViewEncoder(nn.Module):
    """Input normalisation plus a ResNet backbone: one feature vector per view.

    Args:
        config: which backbone and its sizes.

    Attributes:
        feature_dim: F, the size of one view's feature vector.

    Shapes:
        images (V, 1, H, W) linear intensity -> features (V, F)
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        self.input_norm = SonarInputNorm(config.input_transform, config.input_floor_db)
        if config.arch == EncoderArch.COMPACT:
            self.backbone = CompactResNet(config.stage_widths, config.stage_blocks, config.stem_stride)
            self.feature_dim = self.backbone.feature_dim
        else:
            self.backbone, self.feature_dim = _resnet50_one_channel()

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 1:
            raise ValueError(f"encoder expects images [V, 1, H, W], got {tuple(images.shape)}")
        return self.backbone(self.input_norm(images))


def count_parameters(module: nn.Module) -> int:
    """Number of trainable and frozen parameters (buffers excluded)."""
    return sum(p.numel() for p in module.parameters())


def load_encoder_weights(encoder: ViewEncoder, path: str | Path) -> None:
    """Load a compatible weights file into an encoder, in place.

    Accepted: a plain state dict of the backbone (e.g. torchvision's ``resnet50`` ImageNet file:
    its three-channel ``conv1`` is summed over colour to one channel and ``fc`` is dropped), a
    state dict of a :class:`ViewEncoder`, or a ``learn`` checkpoint (its ``encoder.*`` weights).

    Args:
        encoder: the encoder to fill.
        path: the weights file.

    Raises:
        CheckpointError: the file is missing, unreadable or does not fit the encoder.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"encoder weights {path} not found")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"encoder weights {path} cannot be read ({type(exc).__name__})") from None
    state = _extract_encoder_state(raw)
    if state is None:
        raise CheckpointError(f"encoder weights {path} hold no state dict")
    target = encoder.state_dict()
    remapped: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        name = key.removeprefix("module.")
        if not name.startswith("backbone."):
            name = "backbone." + name
        if name.startswith("backbone.fc."):
            continue  # classifier head of an ImageNet model
        if name == "backbone.conv1.weight" and value.dim() == 4 and value.shape[1] == 3:
            value = value.sum(dim=1, keepdim=True)  # RGB stem -> one channel, same response to grey
        remapped[name] = value
    missing = sorted(set(target) - set(remapped))
    unexpected = sorted(set(remapped) - set(target))
    wrong_shape = sorted(k for k in set(target) & set(remapped) if target[k].shape != remapped[k].shape)
    if missing or unexpected or wrong_shape:
        problems = []
        if missing:
            problems.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if unexpected:
            problems.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
        if wrong_shape:
            k = wrong_shape[0]
            problems.append(f"{len(wrong_shape)} of wrong shape (e.g. {k}: file "
                            f"{tuple(remapped[k].shape)}, encoder {tuple(target[k].shape)})")
        raise CheckpointError(f"encoder weights {path} do not fit encoder arch="
                              f"{encoder.config.arch.value}: " + "; ".join(problems))
    encoder.load_state_dict({k: v.to(target[k].dtype) for k, v in remapped.items()}, strict=True)


def _extract_encoder_state(raw: Any) -> dict[str, torch.Tensor] | None:
    if not isinstance(raw, dict):
        return None
    if "state_dict" in raw and isinstance(raw["state_dict"], dict):
        inner = raw["state_dict"]
        if any(k.startswith("encoder.") for k in inner):  # a learn checkpoint
            return {k.removeprefix("encoder."): v for k, v in inner.items() if k.startswith("encoder.")}
        raw = inner
    if not all(isinstance(v, torch.Tensor) for v in raw.values()):
        return None
    if any(k.startswith("encoder.") for k in raw):
        return {k.removeprefix("encoder."): v for k, v in raw.items() if k.startswith("encoder.")}
    return raw
