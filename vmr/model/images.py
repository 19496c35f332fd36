"""The training images of one category, held in memory, batched and flip-augmented.

A collection of a few thousand 64-128 px crops fits in memory as uint8 (6k images at 128 px are
about 300 MB), so training reads every item once through the public reader
(:class:`vmr.data.RenderedCollection` with ``ground_truth=False``: no camera, pose or mesh of the
generator is ever loaded) and then draws batches by index, without a DataLoader: a batch is a
pure function of its indices and flip flags, which makes a run resumable to the same result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from renderers.cameras import mirror_keypoints
from vmr.data import KEYPOINT_NAMES, RenderedCollection, flip_permutation


@dataclass
class ImageSet:
    """N crops of one category.

    Fields:
        images: (N, 3, S, S) uint8 display sRGB, row 0 at the top.
        masks: (N, S, S) bool foreground.
        keypoints: (N, K, 3) float32 (x, y NDC y-up, visible); all zero where ``has_keypoints`` is False.
        has_keypoints: (N,) bool.
        ids: N sample ids.
        category: "bird", "quadruped", ... (one per set).
        keypoint_names: the category's K names; flip: (K,) int64 permutation for mirrored images
            (``flip[k]`` = the keypoint of the original that keypoint k of the mirror is).
        groups: N identity labels (which images show the same animal), or None; read only when
            :func:`load_images` is asked for them (``groups=True``).
    """

    images: torch.Tensor
    masks: torch.Tensor
    keypoints: torch.Tensor
    has_keypoints: torch.Tensor
    ids: list[str]
    category: str
    keypoint_names: list[str]
    flip: torch.Tensor
    groups: list[str] | None = None

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def size(self) -> int:
        return int(self.images.shape[-1])

    def subset(self, index) -> ImageSet:
        index = torch.as_tensor(index, dtype=torch.long)
        return ImageSet(self.images[index], self.masks[index], self.keypoints[index], self.has_keypoints[index],
                        [self.ids[i] for i in index.tolist()], self.category, self.keypoint_names, self.flip,
                        None if self.groups is None else [self.groups[i] for i in index.tolist()])  # fmt: skip

    def batch(self, index, flip=None, device="cpu") -> dict[str, torch.Tensor]:
        """Images ``index`` (B,) as float tensors on ``device``, mirrored where ``flip`` (B,) bool.

        Returns {"image": (B, 3, S, S) float32 in [0, 1], "mask": (B, S, S) float32 {0, 1},
        "keypoints": (B, K, 3), "has_keypoints": (B,) bool, "flip": (B,) bool, "index": (B,) int64}.
        A mirrored image has its keypoints mirrored (x -> -x) and renumbered by ``flip``.
        """
        index = torch.as_tensor(index, dtype=torch.long)
        flip = torch.zeros(len(index), dtype=torch.bool) if flip is None else torch.as_tensor(flip, dtype=torch.bool)
        image = self.images[index].float() / 255.0
        mask = self.masks[index].float()
        kp = self.keypoints[index]
        if bool(flip.any()):
            f4 = flip.view(-1, 1, 1, 1)
            image = torch.where(f4, image.flip(-1), image)
            mask = torch.where(f4[:, 0], mask.flip(-1), mask)
            kp = torch.where(flip.view(-1, 1, 1), mirror_keypoints(kp, self.flip), kp)
        return {
            "image": image.to(device),
            "mask": mask.to(device),
            "keypoints": kp.to(device),
            "has_keypoints": self.has_keypoints[index].to(device),
            "flip": flip.to(device),
            "index": index.to(device),
        }


def load_images(root, split: str = "train", limit: int | None = None, progress: bool = True,
                groups: bool = False) -> ImageSet:  # fmt: skip
    """Read split ``split`` of the rendered collection at ``root`` into memory (no ground truth).

    ``root``: a collection folder, or several separated by commas (read in order and concatenated;
    e.g. collections written in parallel with different seeds). ``groups``: also read each image's
    identity label (:meth:`RenderedCollection.identities`) into ``ImageSet.groups``. Raises
    ValueError when the split is empty or holds several categories.
    """
    roots = [r.strip() for r in str(root).split(",") if r.strip()]
    if len(roots) > 1:
        parts = [load_images(r, split, None, progress, groups) for r in roots]
        merged = concatenate(parts)
        return merged if limit is None else merged.subset(torch.arange(min(int(limit), len(merged))))
    reader = RenderedCollection(root, split=split, ground_truth=False)
    n = len(reader) if limit is None else min(len(reader), int(limit))
    if n == 0:
        raise ValueError(f"collection {str(root)!r} has no images in split {split!r}")
    first = reader[0]
    s = first["image"].shape[-1]
    k = first["keypoints"].shape[0]
    images = torch.empty(n, 3, s, s, dtype=torch.uint8)
    masks = torch.empty(n, s, s, dtype=torch.bool)
    keypoints = torch.zeros(n, k, 3)
    has = torch.zeros(n, dtype=torch.bool)
    ids, categories = [], set()
    for i in tqdm(range(n), desc=f"reading {split} images", disable=not progress, leave=False):
        item = first if i == 0 else reader[i]
        images[i] = (item["image"] * 255.0 + 0.5).clamp(0, 255).to(torch.uint8)
        masks[i] = item["mask"][0] > 0.5
        keypoints[i] = item["keypoints"]
        has[i] = bool(item["has_keypoints"])
        ids.append(item["id"])
        categories.add(item["category"])
    if len(categories) != 1:
        raise ValueError(f"collection {str(root)!r} mixes categories {sorted(categories)}; train one model per category")
    category = categories.pop()
    names = list(KEYPOINT_NAMES.get(category, []))
    flip = torch.as_tensor(np.asarray(flip_permutation(category)) if names else np.zeros(0), dtype=torch.long)
    return ImageSet(images, masks, keypoints, has, ids, category, names, flip,
                    reader.identities()[:n] if groups else None)  # fmt: skip


def concatenate(parts: list[ImageSet]) -> ImageSet:
    """One :class:`ImageSet` of several of one category (ids prefixed by their part's number)."""
    cats = {p.category for p in parts}
    if len(cats) != 1:
        raise ValueError(f"collections of different categories {sorted(cats)} cannot be trained together")
    return ImageSet(torch.cat([p.images for p in parts]), torch.cat([p.masks for p in parts]),
                    torch.cat([p.keypoints for p in parts]), torch.cat([p.has_keypoints for p in parts]),
                    [f"{i}:{sid}" for i, p in enumerate(parts) for sid in p.ids], parts[0].category,
                    parts[0].keypoint_names, parts[0].flip,
                    None if any(p.groups is None for p in parts) else [g for p in parts for g in p.groups])  # fmt: skip
