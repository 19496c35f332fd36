"""Validation of a model on held-out images: mask IoU and PCK@0.1 (no loss ever sees these images)."""

from __future__ import annotations

import torch

from .images import ImageSet


def mask_bbox_side(mask: torch.Tensor) -> torch.Tensor:
    """(B, S, S) masks -> (B,) longer side of each mask's bounding box in NDC units (2 = the crop).

    An empty mask gives 0.
    """
    b, h, w = mask.shape
    fg = mask > 0.5
    rows = fg.any(dim=2)
    cols = fg.any(dim=1)
    ar_h = torch.arange(h, device=mask.device)
    ar_w = torch.arange(w, device=mask.device)
    big = max(h, w) + 1
    r0 = torch.where(rows, ar_h, big).min(1).values
    r1 = torch.where(rows, ar_h, -1).max(1).values
    c0 = torch.where(cols, ar_w, big).min(1).values
    c1 = torch.where(cols, ar_w, -1).max(1).values
    side = torch.maximum(r1 - r0 + 1, c1 - c0 + 1).clamp(min=0).to(torch.float32)
    return side * 2.0 / min(h, w)


def pck(pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor, box_side: torch.Tensor,
        alpha: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Percentage of correct keypoints per keypoint.

    pred, target (B, K, 2) NDC; visible (B, K) bool; box_side (B,) NDC. A keypoint is correct when
    its distance is below ``alpha * box_side``. Returns (per-keypoint fraction (K,), counts (K,));
    keypoints never visible give fraction NaN and count 0. Concretely the reported PCK is the mean
    of the per-keypoint fractions over keypoints with count > 0.
    """
    correct = (torch.linalg.vector_norm(pred - target, dim=-1) < alpha * box_side[:, None]) & visible
    counts = visible.sum(0)
    frac = correct.sum(0).float() / counts.clamp(min=1)
    return torch.where(counts > 0, frac, torch.full_like(frac, float("nan"))), counts


@torch.no_grad()
def evaluate_images(model, objective, images: ImageSet, device, limit: int | None = None,
                    batch_size: int = 32) -> dict[str, float]:  # fmt: skip
    """Mask IoU (silhouette > 0.5 against the mask, mean over images) and PCK@0.1 of ``model``.

    The model runs in eval mode; returns {"iou", "pck" (NaN without keypoints), "images"}.
    """
    was = model.training
    model.eval()
    n = len(images) if limit is None else min(len(images), int(limit))
    ious, preds, targets, vis, sides = [], [], [], [], []
    for s in range(0, n, batch_size):
        batch = images.batch(torch.arange(s, min(s + batch_size, n)), device=device)
        rec = model(batch["image"])
        sil = objective.silhouette(rec, model.faces) > 0.5
        m = batch["mask"] > 0.5
        inter = (sil & m).flatten(1).sum(1).float()
        union = (sil | m).flatten(1).sum(1).float()
        ious.append(torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union)).cpu())
        if model.keypoint_source != "none" and batch["keypoints"].shape[1]:
            proj, defined = objective.projected_keypoints(model, rec)
            kp = batch["keypoints"]
            preds.append(proj.cpu())
            targets.append(kp[..., :2].cpu())
            vis.append(((kp[..., 2] > 0.5) & batch["has_keypoints"][:, None] & defined[None]).cpu())
            sides.append(mask_bbox_side(batch["mask"]).cpu())
    model.train(was)
    out = {"iou": float(torch.cat(ious).mean()), "images": float(n)}
    if preds:
        frac, counts = pck(torch.cat(preds), torch.cat(targets), torch.cat(vis), torch.cat(sides))
        out["pck"] = float(frac[counts > 0].mean()) if bool((counts > 0).any()) else float("nan")
    else:
        out["pck"] = float("nan")
    return out
