"""Evaluation: silhouette IoU for any camera (:mod:`vmr.eval.iou`), mesh distances (:mod:`vmr.eval.chamfer`)."""

from .iou import mask_iou, silhouette_iou, silhouette_masks, soft_iou

__all__ = ["mask_iou", "soft_iou", "silhouette_masks", "silhouette_iou"]
