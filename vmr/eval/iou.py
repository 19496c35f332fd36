"""Silhouette IoU: of masks, of soft masks, and of two meshes seen by any camera.

- :func:`mask_iou`: hard masks (bool, or probabilities thresholded) -> IoU per image.
- :func:`soft_iou`: differentiable IoU of soft masks in [0, 1] (the loss of Kato et al.'s and
  Liu et al.'s silhouette fitting is ``1 - soft_iou``).
- :func:`silhouette_masks` / :func:`silhouette_iou`: hard z-buffer silhouettes (pixel centres
  covered by a face, either side facing) of meshes through any ``renderers.cameras.Camera``.

Convention: where both masks are empty the IoU is 1 (the images agree exactly).
"""

from __future__ import annotations

import torch

import renderers
from renderers import checks


def _pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    checks.check_tensor(pred, "pred")
    checks.check_tensor(target, "target")
    dims = checks.check_shape(pred, "pred", ("B", "H", "W"))
    checks.check_shape(target, "target", ("B", "H", "W"), dims)


def _ratio(inter: torch.Tensor, union: torch.Tensor) -> torch.Tensor:
    """inter, union (B,) -> inter / union, 1 where union is 0 (two empty masks)."""
    empty = union <= 0
    return torch.where(empty, torch.ones_like(inter), inter / torch.where(empty, torch.ones_like(union), union))


def mask_iou(pred: torch.Tensor, target: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """IoU of hard masks, one value per image.

    Args:
        pred, target: (B, H, W) bool masks, or floats where ``value > threshold`` is inside.
        threshold: the cut for floating-point masks (ignored for bool).

    Returns:
        (B,) float64 in [0, 1], no gradient. Concretely, ``out[b] = |P_b & T_b| / |P_b | T_b|``
        over the pixels of image b, with ``P_b = pred[b] > threshold``; 1 where both are empty.
    """
    _pair(pred, target)
    p = pred if pred.dtype == torch.bool else pred > threshold
    t = target if target.dtype == torch.bool else target > threshold
    inter = (p & t).flatten(1).sum(1).double()
    union = (p | t).flatten(1).sum(1).double()
    return _ratio(inter, union)


def soft_iou(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Differentiable IoU of soft masks, one value per image.

    Args:
        pred, target: (B, H, W) floats in [0, 1] (e.g. a rasterizer's alpha), same dtype.

    Returns:
        (B,) of their dtype, differentiable w.r.t. both. Concretely,
        ``out[b] = sum(p * t) / sum(p + t - p * t)`` over the pixels of image b (the product
        t-norm's intersection and union); equal to :func:`mask_iou` on 0/1 masks; 1 where both are 0.
    """
    _pair(pred, target)
    if not (pred.dtype.is_floating_point and pred.dtype == target.dtype):
        raise TypeError(f"soft_iou: pred and target must share one floating dtype, got {pred.dtype} and {target.dtype}")
    inter = (pred * target).flatten(1).sum(1)
    union = (pred + target - pred * target).flatten(1).sum(1)
    return _ratio(inter, union)


def silhouette_masks(verts: torch.Tensor, faces: torch.Tensor, camera, image_size,
                     renderer: str = "torch") -> torch.Tensor:  # fmt: skip
    """Hard silhouettes of meshes: which pixel centres some face covers (front or back).

    Args:
        verts: (B, V, 3) or (V, 3) world-space vertices (a single mesh is seen by every camera).
        faces: (F, 3) int64.
        camera: any ``renderers.cameras.Camera`` of batch C (B and C equal, or one of them 1).
        image_size: S or (H, W) of the masks.
        renderer: the backend that runs the z-buffer.

    Returns:
        (N, H, W) bool, N = max(B, C). Concretely, ``out[n, r, c]`` is True when pixel (r, c)'s
        centre lies inside a face of mesh n projected by camera n (within near/far).
    """
    if verts.dim() == 2:
        verts = verts.unsqueeze(0)
    settings = renderers.RasterSettings(image_size=image_size, double_sided=True)
    mr = renderers.MeshRenderer(settings, renderer=renderer)
    return mr.zbuffer(verts.detach(), faces, camera)[1] >= 0


def silhouette_iou(verts_a: torch.Tensor, faces_a: torch.Tensor, verts_b: torch.Tensor, faces_b: torch.Tensor,
                   camera, image_size, renderer: str = "torch") -> torch.Tensor:  # fmt: skip
    """IoU of the hard silhouettes (:func:`silhouette_masks`) of mesh a and mesh b in each view.

    Args: verts_a (B, V, 3) or (V, 3), faces_a (F, 3); verts_b, faces_b likewise (another
    topology is fine); camera of batch C; image_size S or (H, W); renderer a backend name.

    Returns:
        (N,) float64, N = max(B, C): ``out[n] = mask_iou(masks_a, masks_b)[n]``.
    """
    a = silhouette_masks(verts_a, faces_a, camera, image_size, renderer)
    b = silhouette_masks(verts_b, faces_b, camera, image_size, renderer)
    if a.shape != b.shape:
        raise ValueError(f"silhouette_iou: mesh a gives {tuple(a.shape)} masks, mesh b {tuple(b.shape)}; "
                         "give both the same batch (or one mesh each)")  # fmt: skip
    return mask_iou(a, b)
