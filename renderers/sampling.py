"""The renderer's pixel grid in one place: NDC <-> pixels <-> ``grid_sample``, and image sampling at NDC points.

The rasterizer's NDC (``shared/spec/soft-rasterizer.md``, "Pixel grid and cameras"): the centre of
pixel (row r, column c) of an H x W image is at

    x = (2c + 1 - W) / s,   y = (H - 1 - 2r) / s,   s = min(H, W),

x right, y up, row 0 at the top; the shorter side spans [-1, 1], pixels are square. Pixel
coordinates (u, v) here are OpenCV's: u right, v down, the centre of column c at u = c (so
u = c, v = r at pixel centres). ``torch.nn.functional.grid_sample`` with
``align_corners=False`` puts column c's centre at g_x = (2c + 1 - W) / W and row r's at
g_y = (2r + 1 - H) / H (y down, each side spanning [-1, 1] edge to edge), hence

    g = (x s / W, -y s / H).

Every conversion between these frames (keypoints, texture flow, distance transforms, Chamfer
points) goes through the functions below, never through a hand-written formula.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from . import checks

SAMPLE_MODES = ("bilinear", "nearest")


def image_hw(image_size) -> tuple[int, int]:
    """An image size S or (H, W) -> (H, W) ints >= 1 (``ValueError`` naming the value otherwise)."""
    if isinstance(image_size, bool):
        raise ValueError(f"image_size={image_size!r}: expected an int S or a pair of ints (H, W)")
    if isinstance(image_size, int):
        hw = (image_size, image_size)
    elif isinstance(image_size, (tuple, list, torch.Size)) and len(image_size) == 2:
        hw = (image_size[0], image_size[1])
    else:
        raise ValueError(f"image_size={image_size!r}: expected an int S or a pair of ints (H, W)")
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in hw):
        raise ValueError(f"image_size={image_size!r}: expected positive ints (H, W)")
    return int(hw[0]), int(hw[1])


def _check_points(points, name: str) -> None:
    checks.check_tensor(points, name)
    checks.check_float(points, name)
    if points.dim() < 1 or points.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), got {tuple(points.shape)}")


def ndc_to_pixel(points: torch.Tensor, image_size) -> torch.Tensor:
    """points (..., 2) NDC (x right, y up) -> (..., 2) pixel coordinates (u right, v down).

    Concretely, ``out[..., 0] = (x s + W - 1) / 2`` and ``out[..., 1] = (H - 1 - y s) / 2`` with
    s = min(H, W): the centre of pixel (r, c) maps to (u, v) = (c, r). ``image_size``: S or (H, W).
    """
    _check_points(points, "points")
    h, w = image_hw(image_size)
    s = min(h, w)
    return torch.stack(((points[..., 0] * s + w - 1) / 2, (h - 1 - points[..., 1] * s) / 2), dim=-1)


def pixel_to_ndc(uv: torch.Tensor, image_size) -> torch.Tensor:
    """uv (..., 2) pixel coordinates (u right, v down, centre of column c at u = c) -> (..., 2) NDC.

    The inverse of :func:`ndc_to_pixel`: ``out[..., 0] = (2u + 1 - W) / s``,
    ``out[..., 1] = (H - 1 - 2v) / s``, s = min(H, W).
    """
    _check_points(uv, "uv")
    h, w = image_hw(image_size)
    s = min(h, w)
    return torch.stack(((2 * uv[..., 0] + 1 - w) / s, (h - 1 - 2 * uv[..., 1]) / s), dim=-1)


def ndc_to_grid(points: torch.Tensor, image_size) -> torch.Tensor:
    """points (..., 2) NDC (x right, y up) -> (..., 2) ``grid_sample`` coordinates (align_corners=False).

    Concretely, ``out[..., 0] = x s / W`` and ``out[..., 1] = -y s / H``, s = min(H, W), for an
    image of ``image_size`` S or (H, W): the NDC centre of pixel (r, c) lands on the grid centre of
    the same pixel, for square and non-square images alike.
    """
    _check_points(points, "points")
    h, w = image_hw(image_size)
    s = min(h, w)
    return torch.stack((points[..., 0] * (s / w), points[..., 1] * (-s / h)), dim=-1)


def sample_at_ndc(image: torch.Tensor, points: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Sample an image at points given in the renderer's NDC.

    Args:
        image: (B, C, H, W) float32/float64, e.g. a rendered or input image, a mask or a
            distance transform.
        points: (B, N, 2) NDC (x right, y up, the shorter side spanning [-1, 1]), same dtype
            and device as ``image``.
        mode: "bilinear" (differentiable w.r.t. both inputs) or "nearest".

    Returns:
        (B, N, C). Concretely, ``out[b, n]`` is ``image[b, :, r, c]`` when ``points[b, n]`` is the
        NDC centre of pixel (r, c), bilinearly interpolated between pixel centres; points outside
        the image take the value of the nearest border pixel (``padding_mode="border"``).
    """
    checks.check_tensor(image, "image")
    checks.check_float(image, "image")
    dims = checks.check_shape(image, "image", ("B", "C", "H", "W"))
    checks.check_tensor(points, "points")
    checks.check_float(points, "points")
    checks.check_shape(points, "points", ("B", "N", 2), dims)
    if points.dtype != image.dtype:
        raise TypeError(f"points: dtype {points.dtype} differs from image's {image.dtype}; convert one with .to()")
    checks.check_same_device(image=image, points=points)
    if mode not in SAMPLE_MODES:
        raise ValueError(f"mode={mode!r}: expected one of {', '.join(map(repr, SAMPLE_MODES))}")
    grid = ndc_to_grid(points, (dims["H"], dims["W"])).unsqueeze(2)  # (B, N, 1, 2)
    out = F.grid_sample(image, grid, mode=mode, padding_mode="border", align_corners=False)  # (B, C, N, 1)
    return out.squeeze(-1).transpose(1, 2)
