"""Validation of a model on held-out images: mask IoU and PCK@0.1 (no loss ever sees these images).

Two IoUs: ``iou_hard``, the mesh's own silhouette (:func:`vmr.eval.iou.silhouette_masks`: pixel centres
inside a projected face), the headline; ``iou``, the training objective's soft silhouette above 0.5, which
at the training sigma grows the silhouette by about a pixel all round and so rewards slivers.

PCK is :mod:`vmr.eval.keypoints`' rule, the one ``vmr evaluate`` and ``vmr evaluate-video`` use.
"""

from __future__ import annotations

import math

import torch

from vmr.eval.iou import mask_iou, silhouette_masks
from vmr.eval.keypoints import mask_box_side, mean_pck, pck_per_keypoint

from .images import ImageSet


@torch.no_grad()
def mask_ious(objective, rec, faces: torch.Tensor, masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(soft, hard) mask IoUs, each (B,) float64, of reconstructions against (B, S, S) bool masks.

    Concretely, ``soft[b] = mask_iou(objective.silhouette(rec)[b] > 0.5, masks[b])`` and ``hard[b] =
    mask_iou(silhouette_masks(rec)[b], masks[b])``, the mesh's own silhouette, rendered by the objective's backend.
    """
    soft = mask_iou(objective.silhouette(rec, faces) > 0.5, masks)
    hard = mask_iou(silhouette_masks(rec.verts, faces, rec.camera, masks.shape[-1], objective.renderer_name), masks)
    return soft, hard


@torch.no_grad()
def evaluate_images(model, objective, images: ImageSet, device, limit: int | None = None,
                    batch_size: int = 32) -> dict[str, float]:  # fmt: skip
    """Mask IoUs (mean over images) and PCK@0.1 of ``model``.

    The model runs in eval mode; returns {"iou_hard" (hard silhouette), "iou" (soft silhouette > 0.5),
    "pck" (NaN without keypoints), "images"}.
    """
    was = model.training
    model.eval()
    n = len(images) if limit is None else min(len(images), int(limit))
    ious, hard, preds, targets, vis, sides = [], [], [], [], [], []
    for s in range(0, n, batch_size):
        batch = images.batch(torch.arange(s, min(s + batch_size, n)), device=device)
        rec = model(batch["image"])
        soft_iou, hard_iou = mask_ious(objective, rec, model.faces, batch["mask"] > 0.5)
        ious.append(soft_iou.cpu())
        hard.append(hard_iou.cpu())
        if model.keypoint_source != "none" and batch["keypoints"].shape[1]:
            proj, defined = objective.projected_keypoints(model, rec)
            kp = batch["keypoints"]
            preds.append(proj.cpu())
            targets.append(kp[..., :2].cpu())
            vis.append(((kp[..., 2] > 0.5) & batch["has_keypoints"][:, None] & defined[None]).cpu())
            sides.append(mask_box_side(batch["mask"]).cpu())
    model.train(was)
    out = {"iou_hard": float(torch.cat(hard).mean()), "iou": float(torch.cat(ious).mean()), "images": float(n)}
    score = None  # no keypoints scored: PCK is undefined (NaN)
    if preds:
        score = mean_pck(*pck_per_keypoint(torch.cat(preds), torch.cat(targets), torch.cat(vis), torch.cat(sides)))
    out["pck"] = math.nan if score is None else score
    return out
