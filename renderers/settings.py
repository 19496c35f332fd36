"""Frozen, validated settings of the soft rasterizer (``../shared/spec/soft-rasterizer.md``).

Every knob of the spec lives here with the spec's defaults (those of the original SoftRas).
A bad value raises ``ValueError`` naming the field, the value and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

DIST_MODES = ("euclidean", "barycentric", "hard")
ALPHA_MODES = ("prod", "sum", "hard")
RGB_MODES = ("softmax", "hard")
TEXTURE_TYPES = ("surface", "vertex")
CHANNELS = ("rgba", "alpha")


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"RasterSettings.{name}={value!r}: expected a positive real number")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"RasterSettings.{name}={value!r}: expected a finite number > 0")
    return value


def _choice(name: str, value, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"RasterSettings.{name}={value!r}: expected one of {', '.join(map(repr, allowed))}")
    return value


@dataclass(frozen=True)
class RasterSettings:
    """Settings of one rasterization call.

    Attributes (spec defaults):
        image_size: ``int`` S for an S x S image, or ``(H, W)``. Stored as ``(H, W)``.
        sigma: sharpness of the coverage sigmoid, a squared-NDC distance (1e-5).
        gamma: softmax temperature over normalized depth (1e-4).
        dist_eps: coverage below which a face is culled; sets T = ln(1/dist_eps - 1) * sigma (1e-4).
        near, far: depth range that reaches RGB (1, 100).
        background: RGB of the background pseudo-face, each in [0, 1] ((0, 0, 0)).
        bg_eps: normalized depth of the background pseudo-face (1e-3).
        double_sided: whether back faces reach RGB (False).
        dist_mode: "euclidean" | "barycentric" | "hard".
        alpha_mode: "prod" | "sum" | "hard".
        rgb_mode: "softmax" | "hard".
        texture_type: "surface" (B, F, R*R, 3) | "vertex" (B, F, 3, 3).
        channels: what a call computes and returns ("rgba"):
            - "rgba": the spec's image (B, 4, H, W), RGB then alpha; textures required.
            - "alpha": the alpha channel only, (B, 1, H, W), equal to channel 3 of "rgba" with
              the same settings (steps 1-4 of the spec, which no texture or RGB setting changes),
              and its gradient w.r.t. face_vertices. No textures (pass ``textures=None``); every
              backend skips the RGB work: no depth, facing or near/far tests, no colour gather,
              no softmax, no RGB sums and none of their backward. ``rgb_mode``,
              ``texture_type``, ``background``, ``gamma``, ``bg_eps``, ``near``, ``far`` and
              ``double_sided`` are then unused (still validated).
        chunk_mb: working memory one chunk of pixel-face pairs may use in the torch backend,
            in MiB (512). Bounds the memory of forward and backward alike.
        max_memory_mb: the largest per-pixel state (output image, accumulators and their
            gradients) a call may need, in MiB (8192); a larger request raises ``ValueError``
            before anything is allocated.
    """

    image_size: int | tuple[int, int] = 256
    sigma: float = 1e-5
    gamma: float = 1e-4
    dist_eps: float = 1e-4
    near: float = 1.0
    far: float = 100.0
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bg_eps: float = 1e-3
    double_sided: bool = False
    dist_mode: str = "euclidean"
    alpha_mode: str = "prod"
    rgb_mode: str = "softmax"
    texture_type: str = "surface"
    channels: str = "rgba"
    chunk_mb: float = 512.0
    max_memory_mb: float = 8192.0
    _hw: tuple[int, int] = field(init=False, repr=False, compare=False, default=(0, 0))

    def __post_init__(self):
        size = self.image_size
        if isinstance(size, bool):
            raise ValueError(f"RasterSettings.image_size={size!r}: expected an int or (H, W)")
        if isinstance(size, int):
            hw = (size, size)
        elif isinstance(size, (tuple, list)) and len(size) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) for v in size
        ):
            hw = (int(size[0]), int(size[1]))
        else:
            raise ValueError(f"RasterSettings.image_size={size!r}: expected an int or a pair of ints (H, W)")
        if min(hw) < 1 or max(hw) > 16384:
            raise ValueError(f"RasterSettings.image_size={size!r}: each side must be in [1, 16384]")
        object.__setattr__(self, "image_size", hw)
        object.__setattr__(self, "_hw", hw)
        for name in ("sigma", "gamma", "bg_eps", "chunk_mb", "max_memory_mb"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        eps = self.dist_eps
        if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not (0.0 < float(eps) < 0.5):
            raise ValueError(f"RasterSettings.dist_eps={eps!r}: expected a number in (0, 0.5)")
        object.__setattr__(self, "dist_eps", float(eps))
        near = _positive("near", self.near)
        far = _positive("far", self.far)
        if not far > near:
            raise ValueError(f"RasterSettings.far={far!r}: expected far > near (near={near!r})")
        object.__setattr__(self, "near", near)
        object.__setattr__(self, "far", far)
        bg = self.background
        try:
            bg = tuple(float(v) for v in bg)
        except TypeError:
            raise ValueError(f"RasterSettings.background={bg!r}: expected three numbers in [0, 1]") from None
        if len(bg) != 3 or not all(0.0 <= v <= 1.0 for v in bg):
            raise ValueError(f"RasterSettings.background={self.background!r}: expected three numbers in [0, 1]")
        object.__setattr__(self, "background", bg)
        if not isinstance(self.double_sided, bool):
            raise ValueError(f"RasterSettings.double_sided={self.double_sided!r}: expected True or False")
        _choice("dist_mode", self.dist_mode, DIST_MODES)
        _choice("alpha_mode", self.alpha_mode, ALPHA_MODES)
        _choice("rgb_mode", self.rgb_mode, RGB_MODES)
        _choice("texture_type", self.texture_type, TEXTURE_TYPES)
        _choice("channels", self.channels, CHANNELS)

    # Derived quantities -------------------------------------------------------------
    @property
    def height(self) -> int:
        return self._hw[0]

    @property
    def width(self) -> int:
        return self._hw[1]

    @property
    def scale(self) -> int:
        """s = min(H, W): the shorter side spans [-1, 1] in NDC."""
        return min(self._hw)

    @property
    def alpha_only(self) -> bool:
        """Whether a call computes alpha alone (``channels="alpha"``): output (B, 1, H, W), no textures."""
        return self.channels == "alpha"

    @property
    def out_channels(self) -> int:
        """C of the output (B, C, H, W): 4 for "rgba", 1 for "alpha"."""
        return 1 if self.alpha_only else 4

    @property
    def threshold(self) -> float:
        """T = ln(1/dist_eps - 1) * sigma, the squared NDC distance beyond which faces are culled."""
        return math.log(1.0 / self.dist_eps - 1.0) * self.sigma

    @property
    def sqrt_threshold(self) -> float:
        return math.sqrt(self.threshold)

    def replace(self, **changes) -> RasterSettings:
        """A copy with some fields changed (validated again)."""
        if "image_size" not in changes:
            changes["image_size"] = self._hw
        return replace(self, **changes)
