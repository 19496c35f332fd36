"""ResNet-18 and ResNet-50 encoders with a pluggable normalisation layer.

Written here because torchvision cannot be installed next to the CPU torch build of this
project. The module tree follows torchvision's ResNet (v1.5: the stride of a bottleneck sits on
its 3x3 conv), so that the state-dict keys are torchvision's exactly::

    conv1, bn1, layer{1..4}.{i}.conv{1,2[,3]}, layer{1..4}.{i}.bn{1,2[,3]},
    layer{1..4}.0.downsample.0 (1x1 conv), layer{1..4}.0.downsample.1 (norm), fc

and user-supplied torchvision weights load with :func:`load_torchvision_weights`, also into a
GroupNorm model (norm weight/bias are copied where the shapes agree; running statistics have
nowhere to go and are reported as skipped).

``norm_layer`` is any callable ``channels -> nn.Module``: ``nn.BatchNorm2d`` (torchvision's
default) or :func:`group_norm` (the ACMR-vid encoder: test-time tuning breaks BatchNorm).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import torch
from torch import nn

NormLayer = Callable[[int], nn.Module]

# Blocks per stage and the block type of each supported depth (He et al. 2016, Table 1).
ARCHITECTURES: dict[str, tuple[str, tuple[int, int, int, int]]] = {
    "resnet18": ("basic", (2, 2, 2, 2)),
    "resnet50": ("bottleneck", (3, 4, 6, 3)),
}
STAGE_WIDTHS = (64, 128, 256, 512)  # inner width of each stage; a bottleneck's output is 4x this
STEM_WIDTH = 64


def group_norm(groups: int = 32) -> NormLayer:
    """A ``norm_layer`` of GroupNorm with ``groups`` groups (every ResNet width is a multiple of 32)."""
    if groups < 1:
        raise ValueError(f"groups must be >= 1, got {groups}")
    return partial(_group_norm, groups)


def _group_norm(groups: int, channels: int) -> nn.GroupNorm:
    if channels % groups:
        raise ValueError(f"GroupNorm: {channels} channels are not divisible into {groups} groups")
    return nn.GroupNorm(groups, channels)


def _conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


def _conv1x1(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convs and an identity (or 1x1-projected) shortcut: (B, C_in, H, W) -> (B, C, H/s, W/s)."""

    expansion = 1

    def __init__(self, c_in: int, width: int, stride: int, norm_layer: NormLayer):
        super().__init__()
        c_out = width * self.expansion
        self.conv1 = _conv3x3(c_in, width, stride)
        self.bn1 = norm_layer(width)
        self.conv2 = _conv3x3(width, c_out)
        self.bn2 = norm_layer(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _shortcut(c_in, c_out, stride, norm_layer)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(y)) + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride), 1x1 expand by 4: (B, C_in, H, W) -> (B, 4 width, H/s, W/s)."""

    expansion = 4

    def __init__(self, c_in: int, width: int, stride: int, norm_layer: NormLayer):
        super().__init__()
        c_out = width * self.expansion
        self.conv1 = _conv1x1(c_in, width)
        self.bn1 = norm_layer(width)
        self.conv2 = _conv3x3(width, width, stride)
        self.bn2 = norm_layer(width)
        self.conv3 = _conv1x1(width, c_out)
        self.bn3 = norm_layer(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _shortcut(c_in, c_out, stride, norm_layer)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        return self.relu(self.bn3(self.conv3(y)) + identity)


def _shortcut(c_in: int, c_out: int, stride: int, norm_layer: NormLayer) -> nn.Sequential | None:
    # a projection exactly when the identity cannot be added (torchvision's rule, and its key names .0/.1)
    if stride == 1 and c_in == c_out:
        return None
    return nn.Sequential(_conv1x1(c_in, c_out, stride), norm_layer(c_out))


BLOCKS = {"basic": BasicBlock, "bottleneck": Bottleneck}


class ResNet(nn.Module):
    """ResNet-18/50 trunk; ``num_classes=None`` drops the classifier (``avgpool`` and ``fc``).

    Input (B, 3, H, W) float, ImageNet-normalised if torchvision weights are used.
    :meth:`features` returns layer4's map (B, C_out, ceil(H/32), ceil(W/32)) with C_out = 512
    (ResNet-18) or 2048 (ResNet-50); ``forward`` returns logits (B, num_classes), or the
    features when there is no classifier. ``stem_pool=False`` drops the stem's 3x3 stride-2 max
    pool (``maxpool`` becomes the identity), so layer4's map is (ceil(H/16), ceil(W/16)) at about
    3x the compute: for small inputs, where a 64 px crop would leave a 2 x 2 map. It has no
    parameters, so the state-dict keys (and torchvision weights) are the same either way.
    """

    def __init__(self, arch: str = "resnet18", norm_layer: NormLayer | None = None, num_classes: int | None = 1000,
                 stem_pool: bool = True):  # fmt: skip
        super().__init__()
        if arch not in ARCHITECTURES:
            raise ValueError(f"arch: unknown ResNet {arch!r}; choose one of {sorted(ARCHITECTURES)}")
        if num_classes is not None and num_classes < 1:
            raise ValueError(f"num_classes must be >= 1 or None, got {num_classes}")
        norm_layer = nn.BatchNorm2d if norm_layer is None else norm_layer
        kind, depths = ARCHITECTURES[arch]
        block = BLOCKS[kind]
        self.arch = arch
        self.conv1 = nn.Conv2d(3, STEM_WIDTH, 7, stride=2, padding=3, bias=False)
        self.bn1 = norm_layer(STEM_WIDTH)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1) if stem_pool else nn.Identity()
        c_in = STEM_WIDTH
        for index, (width, depth) in enumerate(zip(STAGE_WIDTHS, depths)):
            first_stride = 1 if index == 0 else 2
            blocks = []
            for i in range(depth):
                blocks.append(block(c_in, width, first_stride if i == 0 else 1, norm_layer))
                c_in = width * block.expansion
            self.add_module(f"layer{index + 1}", nn.Sequential(*blocks))
        self.out_channels = c_in
        if num_classes is not None:
            self.avgpool = nn.AdaptiveAvgPool2d(1)
            self.fc = nn.Linear(c_in, num_classes)
        else:
            self.avgpool = self.fc = None
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, (nn.BatchNorm2d, nn.GroupNorm)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, 3, H, W) -> layer4's map (B, out_channels, ceil(H/32), ceil(W/32)); /16 without the stem pool."""
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"images: expected shape (B, 3, H, W), got {tuple(x.shape)}")
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.features(x)
        if self.fc is None:
            return f
        return self.fc(torch.flatten(self.avgpool(f), 1))


def resnet18(norm_layer: NormLayer | None = None, num_classes: int | None = 1000) -> ResNet:
    return ResNet("resnet18", norm_layer, num_classes)


def resnet50(norm_layer: NormLayer | None = None, num_classes: int | None = 1000) -> ResNet:
    return ResNet("resnet50", norm_layer, num_classes)


@dataclass
class LoadReport:
    """What :func:`load_torchvision_weights` did, key by key.

    loaded: keys copied into the model. skipped: (key, reason) for file entries not used.
    missing: model keys the file did not provide (they keep their initialisation).
    """

    loaded: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        lines = [
            f"loaded {len(self.loaded)} tensors, skipped {len(self.skipped)}, model keys not in file {len(self.missing)}"
        ]
        lines += [f"  skipped {k}: {why}" for k, why in self.skipped]
        lines += [f"  not in file (kept initialisation): {k}" for k in self.missing]
        return "\n".join(lines)


# entries of a BatchNorm that a GroupNorm has no place for
_BN_STATISTICS = ("running_mean", "running_var", "num_batches_tracked")


def load_torchvision_weights(
    model: ResNet, source: str | Path | Mapping[str, torch.Tensor], strict_shapes: bool = False
) -> LoadReport:
    """Copy torchvision ResNet weights (a ``state_dict`` file or mapping) into ``model`` in place.

    Every file tensor whose key and shape match the model's is copied. Into a GroupNorm model,
    BatchNorm ``weight``/``bias`` (C,) go to the GroupNorm's affine weight/bias (same shape;
    the features are renormalised per group instead of by the running statistics, so this is
    an initialisation, not the same function); the running statistics are skipped. Keys the
    model lacks (``fc`` of a headless encoder) and shape mismatches are skipped with a reason;
    with ``strict_shapes=True`` a shape mismatch raises ValueError instead.

    A checkpoint wrapped as ``{"state_dict": ...}`` or with a ``module.`` prefix (DataParallel)
    is unwrapped. Returns a :class:`LoadReport`; ``str(report)`` lists every skipped key.
    """
    if not isinstance(model, ResNet):
        raise TypeError(f"model: expected a vmr.model.resnet.ResNet, got {type(model).__name__}")
    state = _read_state_dict(source)
    own = model.state_dict()
    report = LoadReport()
    update = {}
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            report.skipped.append((key, f"not a tensor ({type(value).__name__})"))
        elif key not in own:
            stat = key.rsplit(".", 1)[-1] in _BN_STATISTICS
            why = "BatchNorm statistic; the model's norm layer keeps none" if stat else "no such key in the model"
            report.skipped.append((key, why))
        elif own[key].shape != value.shape:
            why = f"shape {tuple(value.shape)} in file, {tuple(own[key].shape)} in model"
            if strict_shapes:
                raise ValueError(f"load_torchvision_weights: {key}: {why}")
            report.skipped.append((key, why))
        else:
            update[key] = value
            report.loaded.append(key)
    report.missing = [k for k in own if k not in update]
    model.load_state_dict(update, strict=False)
    return report


def _read_state_dict(source) -> Mapping[str, torch.Tensor]:
    if isinstance(source, Mapping):
        state = source
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"torchvision weights: no file at {str(path)!r}")
        state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, Mapping) and "state_dict" in state and isinstance(state["state_dict"], Mapping):
        state = state["state_dict"]
    if not isinstance(state, Mapping):
        raise TypeError(
            f"torchvision weights: expected a state dict (mapping of names to tensors), got {type(state).__name__}"
        )
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module.") :]: v for k, v in state.items()}
    return state


def count_parameters(model: nn.Module) -> int:
    """Number of scalar parameters (torchvision's ResNet-18: 11,689,512; ResNet-50: 25,557,032)."""
    return sum(math.prod(p.shape) for p in model.parameters())
