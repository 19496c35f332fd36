"""A compact fully-convolutional segmentation network and the :class:`Segmenter` that runs it on frames.

- :class:`SegNetConfig`: the network's settings (frozen; saved in the checkpoint).
- :class:`SegNet`: a small U-Net (GroupNorm, 4 down / 4 up levels), image (B, 3, H, W) in [0, 1]
  with H, W multiples of 16 -> foreground logits (B, 1, H, W).
- :class:`Segmenter`: the protocol ``__call__(image (H, W, 3) uint8) -> mask (H, W) bool``.
- :class:`NetSegmenter`: a :class:`SegNet` run on the frame resized to ``size`` px on its longer side,
  zero-padded to a multiple of 16, its logits cropped and resized back to the frame's size.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

MULTIPLE = 16  # 4 stride-2 levels: the input's sides must divide by 2**4


@dataclasses.dataclass(frozen=True)
class SegNetConfig:
    """Settings of :class:`SegNet`.

    Args:
        width: channels of the first level (level l has ``width * 2**l``, l = 0..4).
        groups: GroupNorm groups (must divide ``width``).
    """

    width: int = 8
    groups: int = 4

    def __post_init__(self):
        for name in ("width", "groups"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"SegNetConfig.{name}={value!r}: expected a positive int")
        if self.width % self.groups:
            raise ValueError(f"SegNetConfig.groups={self.groups} must divide width={self.width}")


def _block(c_in: int, c_out: int, groups: int) -> nn.Sequential:
    """Two 3x3 conv + GroupNorm + ReLU; (B, c_in, H, W) -> (B, c_out, H, W)."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.GroupNorm(groups, c_out), nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.GroupNorm(groups, c_out), nn.ReLU(inplace=True),
    )  # fmt: skip


class SegNet(nn.Module):
    """A compact U-Net. Concretely, ``forward(x)[b, 0, i, j]`` is the foreground logit of pixel (i, j)
    of image b, for x (B, 3, H, W) float in [0, 1] with H, W multiples of 16."""

    def __init__(self, config: SegNetConfig | None = None):
        super().__init__()
        self.config = config = config or SegNetConfig()
        w, g = config.width, config.groups
        chans = [w * 2**level for level in range(5)]
        self.down = nn.ModuleList([_block(3, chans[0], g)] + [_block(chans[i], chans[i + 1], g) for i in range(4)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(chans[i + 1], chans[i], 2, stride=2) for i in range(4)])
        self.fuse = nn.ModuleList([_block(2 * chans[i], chans[i], g) for i in range(4)])
        self.head = nn.Conv2d(chans[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> logits (B, 1, H, W)."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"SegNet input: expected (B, 3, H, W), got {tuple(x.shape)}")
        if x.shape[2] % MULTIPLE or x.shape[3] % MULTIPLE:
            raise ValueError(f"SegNet input: H, W = {tuple(x.shape[2:])} must be multiples of {MULTIPLE}")
        skips = []
        h = x * 2.0 - 1.0  # centre the input
        for level, block in enumerate(self.down):
            h = block(h if level == 0 else F.max_pool2d(h, 2))
            skips.append(h)
        for level in reversed(range(4)):  # skips[level] has the resolution of up[level]'s output
            h = self.fuse[level](torch.cat([self.up[level](h), skips[level]], dim=1))
        return self.head(h)


@runtime_checkable
class Segmenter(Protocol):
    """Anything that maps a frame (H, W, 3) uint8 to its foreground mask (H, W) bool."""

    def __call__(self, image: np.ndarray) -> np.ndarray: ...


def check_frame(image) -> np.ndarray:
    """``image`` as (H, W, 3) uint8, or a TypeError / ValueError naming what is wrong."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image: expected a numpy array (H, W, 3) uint8, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TypeError(f"image: expected dtype uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"image: expected shape (H, W, 3), got {image.shape}")
    return image


class NetSegmenter:
    """A :class:`Segmenter` running ``net`` (a :class:`SegNet`) at ``size`` px on the longer side.

    Concretely, for a frame (H, W, 3): resize to (h, w) = round((H, W) * size / max(H, W)), pad
    bottom/right with zeros to multiples of 16, run the net, crop the logits to (h, w), resize them
    bilinearly to (H, W) and threshold at ``threshold`` (a logit; 0 = probability 0.5).
    """

    def __init__(self, net: SegNet, size: int = 128, device="cpu", threshold: float = 0.0):
        if not isinstance(size, int) or isinstance(size, bool) or size < MULTIPLE:
            raise ValueError(f"size={size!r}: expected an int >= {MULTIPLE}")
        self.net = net.to(device).eval()
        self.size, self.device, self.threshold = size, torch.device(device), float(threshold)

    @torch.no_grad()
    def logits(self, image: np.ndarray) -> torch.Tensor:
        """(H, W, 3) uint8 -> foreground logits (H, W) float32 on the CPU."""
        image = check_frame(image)
        H, W = image.shape[:2]
        scale = self.size / max(H, W)
        h, w = max(1, round(H * scale)), max(1, round(W * scale))
        x = torch.from_numpy(image).to(self.device).permute(2, 0, 1)[None].float() / 255.0
        x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        x = F.pad(x, (0, -w % MULTIPLE, 0, -h % MULTIPLE))
        out = self.net(x)[:, :, :h, :w]
        return F.interpolate(out, size=(H, W), mode="bilinear", align_corners=False)[0, 0].float().cpu()

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (H, W) bool foreground mask."""
        return (self.logits(image) > self.threshold).numpy()
