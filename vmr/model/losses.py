"""Losses of the reconstruction model, each with the reduction the weights assume.

Reductions (issue 13's conventions; the weights in :class:`LossWeights` mean what they say only
with these):

- mask: per image 1 - sum(p m) / sum(p + m - p m) (soft negative IoU), mean over the batch;
- keypoints: unsquared 2-D distance in NDC, mean over the visible keypoints of the whole batch;
- texture-flow distance transform: the mask's distance transform (grid units) sampled where the
  flow sends each texel, mean over B, F and R^2;
- camera (CMR's): hinge(1 - <q, q*>^2 - margin) mean over the batch + mean squared error of
  scale and translation;
- dV: squared L2 norm per vertex, mean over batch and vertices;
- texture cycle (UMR): squared distance in grid units between where the flow sends a texel and
  where the predicted camera projects that texel's point of the predicted mesh, mean over the
  visible texels of the batch;
- texture: a perceptual distance per image between render and image, both masked by the
  ground-truth mask, mean over the batch (pluggable: :class:`PerceptualLoss`);
- Laplacian and ARAP come from :mod:`vmr.meshreg` (sum over vertices / directed edges, mean
  over the batch); :func:`combine_losses` only weights them.

Coordinates: texture-flow coordinates are ``grid_sample`` grids of the input crop (x right, y
down, align_corners=False: pixel column c has centre x = (2c + 1) / W - 1), sampled with
padding_mode="border"; keypoints are the renderer's NDC (x right, y up).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from torch import nn

import renderers.sampling

IOU_EPS = 1e-12  # keeps the soft IoU finite on an empty prediction and empty mask (loss 1 there)
SSIM_WINDOW = 7  # the SSIM window below MSSSIM_MIN_SIDE
MSSSIM_MIN_SIDE = 161  # pytorch-msssim asserts side > (11 - 1) * 2^4 = 160 for its 5-scale MS-SSIM


def _check(x, name: str, rank: int | tuple[int, ...]) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got {x.dtype}")
    ranks = (rank,) if isinstance(rank, int) else rank
    if x.dim() not in ranks:
        raise ValueError(f"{name}: expected rank {' or '.join(map(str, ranks))}, got shape {tuple(x.shape)}")
    return x


def _as_bhw(x: torch.Tensor, name: str) -> torch.Tensor:
    """(B, H, W) or (B, 1, H, W) -> (B, H, W)."""
    _check(x, name, (3, 4))
    if x.dim() == 4:
        if x.shape[1] != 1:
            raise ValueError(f"{name}: expected (B, H, W) or (B, 1, H, W), got {tuple(x.shape)}")
        x = x[:, 0]
    return x


def _same_shape(a: torch.Tensor, b: torch.Tensor, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{na} {tuple(a.shape)} and {nb} {tuple(b.shape)} must have the same shape")


# ----------------------------------------------------------------------------------------- mask


def mask_loss(silhouette: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Soft negative IoU. silhouette, mask (B, H, W) or (B, 1, H, W) in [0, 1] -> scalar.

    Concretely, loss = mean_b [1 - sum_xy(p m) / sum_xy(p + m - p m)], p = silhouette[b], m = mask[b]:
    0 for identical binary masks, 1 for disjoint ones.
    """
    p, m = _as_bhw(silhouette, "silhouette"), _as_bhw(mask, "mask")
    _same_shape(p, m, "silhouette", "mask")
    inter = (p * m).sum((1, 2))
    union = (p + m - p * m).sum((1, 2))
    return (1 - inter / union.clamp(min=IOU_EPS)).mean()


def mask_cover_loss(points: torch.Tensor, mask: torch.Tensor, max_points: int = 1024) -> torch.Tensor:
    """Every mask pixel near some projected vertex. points (B, V, 2) NDC; mask (B, S, S) -> scalar.

    The soft silhouette's gradient reaches only a few pixels past its edge, so a wing or a leg
    that the mesh does not yet cover exerts no pull; this one-sided Chamfer term does. Pixels are
    taken on a grid of stride k = ceil(S / sqrt(max_points)) (deterministic, no sampling).
    Concretely, with q_j the NDC centres of those pixels and w_bj = [mask[b] > 0.5 at q_j]:
    loss = mean_b sum_j w_bj min_v |q_j - points[b, v]|^2 / max(1, sum_j w_bj).
    """
    _check(points, "points", 3)
    m = _as_bhw(mask, "mask")
    if points.shape[-1] != 2 or points.shape[0] != m.shape[0]:
        raise ValueError(f"points: expected (B={m.shape[0]}, V, 2) NDC, got {tuple(points.shape)}")
    _, h, w = m.shape
    k = max(1, math.ceil(math.sqrt(h * w / max_points)))
    rows = torch.arange(k // 2, h, k, device=m.device)
    cols = torch.arange(k // 2, w, k, device=m.device)
    weight = (m.index_select(1, rows).index_select(2, cols) > 0.5).to(points.dtype).flatten(1)  # (B, P)
    vv, uu = torch.meshgrid(rows.to(points.dtype), cols.to(points.dtype), indexing="ij")
    grid = renderers.sampling.pixel_to_ndc(torch.stack([uu, vv], -1).reshape(-1, 2), (h, w))  # (P, 2)
    # The nearest vertex is chosen without a graph (cdist, no (B, P, V, 2) difference tensor); the
    # distance to it is then recomputed with one: the value and gradient of amin over vertices,
    # except at exact ties, where amin would split the gradient and this gives it to one vertex.
    with torch.no_grad():  # cdist broadcasts the (1, P, 2) grid over the batch
        nearest = torch.cdist(grid[None], points.detach(), compute_mode="donot_use_mm_for_euclid_dist").argmin(-1)  # (B, P)
    closest = points.gather(1, nearest[..., None].expand(-1, -1, 2))  # (B, P, 2)
    d2 = (grid[None] - closest).square().sum(-1)  # (B, P); exact gradient at 0
    return ((weight * d2).sum(1) / weight.sum(1).clamp(min=1)).mean()


# ------------------------------------------------------------------------------------ keypoints


def keypoint_loss(pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """Mean unsquared 2-D distance over visible keypoints. pred, target (B, K, 2) NDC; visible (B, K) -> scalar.

    Concretely, loss = sum_bk vis[b, k] |pred[b, k] - target[b, k]| / sum_bk vis[b, k] (0 when none is visible).
    """
    _check(pred, "pred", 3)
    _check(target, "target", 3)
    _same_shape(pred, target, "pred", "target")
    if pred.shape[-1] != 2:
        raise ValueError(f"pred: expected (B, K, 2) keypoints, got {tuple(pred.shape)}")
    if not isinstance(visible, torch.Tensor) or visible.shape != pred.shape[:2]:
        shape = tuple(visible.shape) if isinstance(visible, torch.Tensor) else type(visible).__name__
        raise ValueError(f"visible: expected shape (B, K) = {tuple(pred.shape[:2])}, got {shape}")
    vis = visible.to(pred.dtype)
    dist = torch.linalg.vector_norm(pred - target, dim=-1)  # gradient 0 (not NaN) at distance 0
    return (vis * dist).sum() / vis.sum().clamp(min=1)


# ---------------------------------------------------------------- texture-flow distance transform


def mask_distance_transform(mask: torch.Tensor | np.ndarray, threshold: float = 0.5) -> torch.Tensor:
    """Distance of each pixel to the mask, in grid units. mask (B, H, W) or (B, 1, H, W) -> (B, 1, H, W).

    Concretely, out[b, 0, y, x] = min over mask pixels (y', x') of
    sqrt((2 (x - x') / W)^2 + (2 (y - y') / H)^2), i.e. the Euclidean distance in ``grid_sample``
    units (a pixel is 2/W wide and 2/H tall); 0 inside the mask (mask > threshold). Computed per
    image with scipy's exact EDT, float32, on the mask's device, without gradient. An empty mask
    gives all zeros (no information, so no pull).
    """
    as_tensor = torch.as_tensor(mask)
    device = as_tensor.device
    m = _as_bhw(as_tensor.detach().to("cpu", torch.float32), "mask").numpy() > threshold
    _, h, w = m.shape
    out = np.zeros(m.shape, dtype=np.float32)
    for b in range(m.shape[0]):
        if m[b].any():  # EDT of ~m: distance of each outside pixel to the nearest inside pixel
            out[b] = ndimage.distance_transform_edt(~m[b], sampling=(2.0 / h, 2.0 / w))
    return torch.from_numpy(out).unsqueeze(1).to(device)


def flow_dt_loss(texel_coords: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """The flow must sample inside the mask. texel_coords (B, F, T, 2), distance (B, 1, H, W) -> scalar.

    texel_coords: the texture flow sampled at the (F, T = R^2) texel table, i.e. where each texel
    takes its colour in the input crop, in grid units (x right, y down). distance: from
    :func:`mask_distance_transform`. Concretely, loss = mean_{b, f, t} D_b(texel_coords[b, f, t]),
    with D_b the bilinear (align_corners=False, border-padded) interpolation of distance[b, 0].
    """
    _check(texel_coords, "texel_coords", 4)
    _check(distance, "distance", 4)
    if texel_coords.shape[-1] != 2:
        raise ValueError(f"texel_coords: expected (B, F, T, 2), got {tuple(texel_coords.shape)}")
    if distance.shape[1] != 1 or distance.shape[0] != texel_coords.shape[0]:
        raise ValueError(f"distance: expected (B={texel_coords.shape[0]}, 1, H, W), got {tuple(distance.shape)}")
    sampled = F.grid_sample(
        distance.to(texel_coords.dtype), texel_coords, mode="bilinear", padding_mode="border", align_corners=False
    )
    return sampled.mean()


# --------------------------------------------------------------------------------------- camera


def camera_loss(cam: torch.Tensor, target: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """CMR's camera loss. cam, target (B, 7) = (scale, tx, ty, qw, qx, qy, qz) -> scalar.

    Concretely, loss = mean_b max(0, 1 - <q_b, q*_b>^2 - margin) + mean_{b, i in scale, tx, ty}
    (cam[b, i] - target[b, i])^2, quaternions normalised first; q and -q are the same rotation
    (loss 0), and 1 - <q, q*>^2 = sin^2(angle / 2) for a rotation of ``angle`` between them.
    """
    _check(cam, "cam", 2)
    _check(target, "target", 2)
    _same_shape(cam, target, "cam", "target")
    if cam.shape[1] != 7:
        raise ValueError(f"cam: expected (B, 7) = (scale, tx, ty, qw, qx, qy, qz), got {tuple(cam.shape)}")
    if margin < 0:
        raise ValueError(f"margin: expected >= 0, got {margin}")
    q = F.normalize(cam[:, 3:], dim=-1)
    q_target = F.normalize(target[:, 3:], dim=-1)
    rotation = F.relu(1 - (q * q_target).sum(-1).square() - margin).mean()
    return rotation + (cam[:, :3] - target[:, :3]).square().mean()


# ---------------------------------------------------------------------------------- deformation


def deform_loss(dV: torch.Tensor) -> torch.Tensor:
    """L2 penalty on the per-vertex deformation. dV (B, V, 3) -> scalar mean_{b, v} |dV[b, v]|^2."""
    _check(dV, "dV", 3)
    if dV.shape[-1] != 3:
        raise ValueError(f"dV: expected (B, V, 3), got {tuple(dV.shape)}")
    return dV.square().sum(-1).mean()


def texture_cycle_loss(texel_coords: torch.Tensor, projected: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """UMR's texture cycle: the flow must send each visible texel to where the mesh puts it.

    texel_coords (B, F, T, 2): the texture flow at the texel table (grid units, x right, y down);
    projected (B, F, T, 2): each texel centre of the predicted mesh projected by the predicted
    camera, in the same grid units; visible (B, F, T) bool: texels the z-buffer sees. Concretely,
    loss = sum_{visible} |texel_coords - projected|^2 / max(1, #visible). Both sides carry gradients:
    the flow is pulled toward the projection and the shape and camera toward the flow.
    """
    _check(texel_coords, "texel_coords", 4)
    _same_shape(texel_coords, projected, "texel_coords", "projected")
    if texel_coords.shape[-1] != 2:
        raise ValueError(f"texel_coords: expected (B, F, T, 2), got {tuple(texel_coords.shape)}")
    if visible.shape != texel_coords.shape[:-1] or visible.dtype != torch.bool:
        raise ValueError(f"visible: expected bool {tuple(texel_coords.shape[:-1])}, got {visible.dtype} "
                         f"{tuple(visible.shape)}")  # fmt: skip
    d = (texel_coords - projected).square().sum(-1)
    return (d * visible.to(d.dtype)).sum() / visible.sum().clamp(min=1).to(d.dtype)


# ------------------------------------------------------------------------ perceptual distances


class Distance(NamedTuple):
    """A perceptual distance per image, value (B,), and the name of the method that computed it."""

    value: torch.Tensor
    method: str


@runtime_checkable
class PerceptualLoss(Protocol):
    """pred, target (B, 3, H, W) in [0, 1] -> Distance (value (B,), >= 0, 0 for identical images)."""

    name: str

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> Distance: ...


class SSIMPerceptual:
    """The default distance, no pretrained weights: L1 + (1 - SSIM) per image.

    Below MSSSIM_MIN_SIDE (161 px on the shorter side) SSIM with a 7-pixel Gaussian window
    (method "l1+ssim7"); from 161 px on, 5-scale MS-SSIM with the 11-pixel window
    (method "l1+msssim"), from ``pytorch-msssim``. L1 is the mean absolute difference over
    pixels and channels. Concretely, value[b] = mean|pred[b] - target[b]| + 1 - S(pred[b], target[b]).
    """

    name = "ssim"

    def method(self, height: int, width: int) -> str:
        return "l1+msssim" if min(height, width) >= MSSSIM_MIN_SIDE else "l1+ssim7"

    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> Distance:
        import pytorch_msssim

        _check_images(pred, target)
        method = self.method(*pred.shape[-2:])
        if method == "l1+msssim":
            similarity = pytorch_msssim.ms_ssim(pred, target, data_range=1.0, size_average=False)
        else:
            similarity = pytorch_msssim.ssim(pred, target, data_range=1.0, size_average=False, win_size=SSIM_WINDOW)
        l1 = (pred - target).abs().mean((1, 2, 3))
        return Distance(l1 + 1 - similarity, method)


def _check_images(pred: torch.Tensor, target: torch.Tensor) -> None:
    _check(pred, "pred", 4)
    _check(target, "target", 4)
    _same_shape(pred, target, "pred", "target")
    if pred.shape[1] != 3:
        raise ValueError(f"pred: expected (B, 3, H, W) RGB images, got {tuple(pred.shape)}")


# AlexNet's feature convs in torchvision's ``features`` Sequential: (index, in, out, kernel, stride, padding);
# LPIPS compares the ReLU output after each of them.
ALEXNET_CONVS = ((0, 3, 64, 11, 4, 2), (3, 64, 192, 5, 1, 2), (6, 192, 384, 3, 1, 1), (8, 384, 256, 3, 1, 1),
                 (10, 256, 256, 3, 1, 1))  # fmt: skip
ALEXNET_POOL_AFTER = (0, 3)  # a 3x3 stride-2 max pool follows these convs (before the next tapped conv)
# LPIPS's input standardisation for images in [-1, 1] (Zhang et al. 2018, their ScalingLayer constants)
LPIPS_SHIFT = (-0.030, -0.088, -0.188)
LPIPS_SCALE = (0.458, 0.448, 0.450)


class AlexLPIPS(nn.Module):
    """LPIPS with AlexNet features (Zhang et al. 2018), for user-supplied weights.

    Weights: torchvision's AlexNet state dict (keys ``features.{0,3,6,8,10}.{weight,bias}``; the
    classifier is ignored) and the LPIPS linear layers (the ``lpips`` package's ``alex.pth``:
    keys ``lin{0..4}.model.1.weight`` of shape (1, C_k, 1, 1)). Build with :func:`load_lpips_alex`.
    Concretely, value[b] = sum_k mean_xy sum_c w_k[c] (f̂_k(pred)[b, c, y, x] - f̂_k(target)[b, c, y, x])^2,
    f̂ the features normalised to unit length over channels.
    """

    name = "lpips-alex"

    def __init__(self):
        super().__init__()
        self.convs = nn.ModuleList(nn.Conv2d(i, o, k, stride=s, padding=p) for _, i, o, k, s, p in ALEXNET_CONVS)
        self.lins = nn.ModuleList(nn.Conv2d(o, 1, 1, bias=False) for _, _, o, _, _, _ in ALEXNET_CONVS)
        self.register_buffer("shift", torch.tensor(LPIPS_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(LPIPS_SCALE).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)  # a fixed metric; gradients flow to the images only

    def features(self, images: torch.Tensor) -> list[torch.Tensor]:
        x = ((images * 2 - 1) - self.shift) / self.scale
        taps = []
        for (index, *_), conv in zip(ALEXNET_CONVS, self.convs):
            x = F.relu(conv(x))
            taps.append(x)
            if index in ALEXNET_POOL_AFTER:
                x = F.max_pool2d(x, 3, stride=2)
        return taps

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> Distance:
        _check_images(pred, target)
        total = 0
        for lin, a, b in zip(self.lins, self.features(pred), self.features(target)):
            a = a / (a.square().sum(1, keepdim=True).sqrt() + 1e-10)
            b = b / (b.square().sum(1, keepdim=True).sqrt() + 1e-10)
            total = total + lin((a - b).square()).mean((1, 2, 3))
        return Distance(total, self.name)


def load_lpips_alex(alexnet_path: str | Path | None = None, lpips_path: str | Path | None = None) -> AlexLPIPS:
    """AlexNet-LPIPS from user-supplied weight files (none ship: they need ImageNet training).

    alexnet_path: torchvision AlexNet state dict (``alexnet-owt-7be5be79.pth``); lpips_path: the
    linear layers (``lpips`` package's ``weights/v0.1/alex.pth``). Raises ValueError when a path
    is not given, FileNotFoundError when a file is missing, KeyError naming the missing keys.
    """
    if alexnet_path is None or lpips_path is None:
        raise ValueError(
            "lpips-alex needs user-supplied weights: alexnet_path (torchvision AlexNet state dict) and "
            "lpips_path (the lpips package's alex.pth); none ship with vmr. Use the 'ssim' perceptual "
            "loss to train without pretrained weights."
        )
    model = AlexLPIPS()
    alex, lins = _load_file(alexnet_path, "alexnet_path"), _load_file(lpips_path, "lpips_path")
    state = {}
    for k, (index, *_) in enumerate(ALEXNET_CONVS):
        for part in ("weight", "bias"):
            state[f"convs.{k}.{part}"] = _take(alex, f"features.{index}.{part}", "alexnet_path")
        state[f"lins.{k}.weight"] = _take(lins, f"lin{k}.model.1.weight", "lpips_path")
    model.load_state_dict(state)  # raises on a shape mismatch, naming the key
    return model


def _load_file(path, name: str) -> Mapping[str, torch.Tensor]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{name}: no file at {str(path)!r}")
    return torch.load(path, map_location="cpu", weights_only=True)


def _take(state: Mapping[str, torch.Tensor], key: str, name: str) -> torch.Tensor:
    if key not in state:
        raise KeyError(f"{name}: the file has no {key!r} (found {len(state)} keys, e.g. {list(state)[:3]})")
    return state[key]


PERCEPTUAL: dict[str, Callable[..., PerceptualLoss]] = {}


def register_perceptual(name: str, factory: Callable[..., PerceptualLoss]) -> None:
    """Make ``make_perceptual(name, **kwargs)`` call ``factory(**kwargs)``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty string, got {name!r}")
    PERCEPTUAL[name] = factory


def make_perceptual(name: str = "ssim", **kwargs) -> PerceptualLoss:
    """The perceptual distance registered as ``name`` ("ssim" default; "lpips-alex" with weight paths)."""
    if name not in PERCEPTUAL:
        raise ValueError(f"perceptual loss {name!r} is not registered; registered: {sorted(PERCEPTUAL)}")
    return PERCEPTUAL[name](**kwargs)


register_perceptual("ssim", SSIMPerceptual)
register_perceptual("lpips-alex", load_lpips_alex)


def texture_loss(render: torch.Tensor, image: torch.Tensor, mask: torch.Tensor, metric: PerceptualLoss) -> dict:
    """Perceptual distance of the textured render to the image inside the ground-truth mask.

    render, image (B, 3, H, W) in [0, 1] (the render unshaded); mask (B, H, W) or (B, 1, H, W).
    The caller renders with shape and camera detached (``verts.detach()``, ``cam.detach()``), so
    this loss trains the texture flow (and the shared encoder) only, not the geometry.
    Returns {"loss": scalar = mean_b metric(render[b] m[b], image[b] m[b]), "metric": method name that ran}.
    """
    m = _as_bhw(mask, "mask").unsqueeze(1)
    _check_images(render, image)
    if m.shape[0] != render.shape[0] or m.shape[2:] != render.shape[2:]:
        raise ValueError(f"mask {tuple(mask.shape)} does not match render {tuple(render.shape)}")
    m = m.to(render.dtype)
    distance = metric(render * m, image * m)
    return {"loss": distance.value.mean(), "metric": distance.method}


# -------------------------------------------------------------------------------------- weights


@dataclass(frozen=True)
class LossWeights:
    """Weight of each loss term; 0 switches a term off (it need not be computed then).

    Paper (Li et al. 2020): mask 3.0, texture 3.0, laplacian 0.0008, keypoint 5.0, arap 10.0.
    From CMR: flow_dt 0.5, camera (prior, warm-up only) 2.0. deform: not a paper weight; 10.0 is
    CMR's deform_reg_wt (CMR puts it on the mean unsquared norm, here the mean squared norm);
    stage 1 uses it with the symmetric dV, to be tuned. mask_cover: an addition (neither paper
    nor CMR), :func:`mask_cover_loss`; off unless set. texture_cycle: UMR's
    (:func:`texture_cycle_loss`, 0.5 in the self-supervised setting); off unless set.
    """

    mask: float = 3.0
    texture: float = 3.0
    laplacian: float = 0.0008
    keypoint: float = 5.0
    arap: float = 10.0
    flow_dt: float = 0.5
    camera: float = 2.0
    deform: float = 10.0
    mask_cover: float = 0.0
    texture_cycle: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"LossWeights.{f.name}: expected a finite number >= 0, got {value!r}")

    def active(self) -> dict[str, float]:
        """name -> weight of the terms that are on."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) > 0}


def combine_losses(terms: Mapping[str, torch.Tensor], weights: LossWeights) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted sum of the active terms -> (total scalar tensor, {name: weighted value as float, "total": ...}).

    terms: name (a LossWeights field) -> unweighted scalar tensor. A term whose weight is 0 may
    be missing and is ignored; an active term that is missing, an unknown name or a non-scalar
    raises ValueError.
    """
    if not isinstance(weights, LossWeights):
        raise TypeError(f"weights: expected LossWeights, got {type(weights).__name__}")
    known = {f.name for f in fields(LossWeights)}
    unknown = sorted(set(terms) - known)
    if unknown:
        raise ValueError(f"terms: unknown loss names {unknown}; known: {sorted(known)}")
    active = weights.active()
    missing = sorted(set(active) - set(terms))
    if missing:
        raise ValueError(f"terms: {missing} have nonzero weights but were not computed (set their weight to 0)")
    total, log = None, {}
    for name, w in active.items():
        term = terms[name]
        if not isinstance(term, torch.Tensor) or term.numel() != 1:
            raise ValueError(f"terms[{name!r}]: expected a scalar tensor, got {term!r}")
        weighted = w * term.reshape(())
        total = weighted if total is None else total + weighted
        log[name] = float(weighted.detach())
    if total is None:
        raise ValueError("weights: every loss weight is 0; nothing to optimise")
    log["total"] = float(total.detach())
    return total, log
