"""``torch.utils.data.Dataset`` readers of the folders made by ``vmr data collection`` / ``vmr data video``.

Both read lazily (index / annotation JSON at construction, images per item) and return a
:class:`vmr.data.types.DatasetItem`, the format :class:`vmr.data.realvideo.RealVideo` returns
too; batch them with :func:`vmr.data.types.collate`.

Ground truth (the renderer's camera, the pose time, the asset, the GT mesh) sits under keys
starting with ``gt_``. ``ground_truth=False`` (what a model's training loader uses) reads none of
it: the items hold only what a real dataset would (image, mask, keypoints, crop box), and the
reader's own records keep only the ids, splits and keypoint annotations, so nothing derived from
the renderer's cameras or meshes reaches the model.

Collections mixing categories with different keypoint counts cannot be batched (collate raises,
naming ``keypoints``); keep one category per collection.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from vmr.data.crop import CropRecord, crop_pixels_to_ndc
from vmr.data.imageio import mask_tensor, read_mask, read_rgb, rgb_tensor
from vmr.data.types import SPLITS, DatasetItem

KINDS = ("collection", "video")
#: The index entries a reader keeps with ``ground_truth=False`` (no config, assets, light).
ANNOTATION_INDEX_KEYS = {"collection": ("kind", "version", "splits"),
                         "video": ("kind", "version", "category", "num_frames", "fps", "size", "keypoint_names",
                                   "eval_frames")}  # fmt: skip


def read_index(root, kind: str | None = None) -> dict:
    """``root/index.json`` of a folder made by ``vmr data``; ``kind`` "collection" / "video" / None (either).

    Raises FileNotFoundError (with the command that makes one) or ValueError (another kind).
    """
    root = Path(root)
    p = root / "index.json"
    if not p.exists():
        made_by = f"`vmr data {kind} --out {root}`" if kind else "`vmr data collection` or `vmr data video`"
        raise FileNotFoundError(f"{root} has no index.json (not a folder made by vmr data); make one with {made_by}")
    index = json.loads(p.read_text())
    allowed = (kind,) if kind else KINDS
    if index.get("kind") not in allowed:
        raise ValueError(f"{p} is a {index.get('kind')!r} folder, expected {' or '.join(map(repr, allowed))}")
    return index


def keypoints_ndc(kp: dict, size: int) -> tuple[torch.Tensor, bool]:
    """A stored keypoint record {"uv" crop pixels, "visible", "present"} -> ((K, 3) float32 NDC rows, any present).

    Rows of keypoints the topology lacks (present 0) are (0, 0, 0); see :class:`DatasetItem`.
    """
    uv = np.asarray(kp["uv"], np.float64).reshape(-1, 2)
    vis = np.asarray(kp["visible"], np.float32).reshape(-1)
    present = np.asarray(kp.get("present", np.ones(len(uv))), bool).reshape(-1)
    out = np.zeros((len(uv), 3), np.float32)
    out[:, :2] = crop_pixels_to_ndc(uv, size)
    out[:, 2] = vis
    out[~present] = 0.0
    return torch.from_numpy(out), bool(present.any())


def _ground_truth(cam: dict, frame_time: float, asset: str) -> dict:
    """The ``gt_`` camera entries of a :class:`DatasetItem` from a stored camera record."""
    wp = cam["weak_perspective"]
    f = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
    return {"gt_K": f(cam["K"]), "gt_R": f(cam["R"]), "gt_t": f(cam["t"]), "gt_wp_scale": f(wp["scale"]),
            "gt_wp_translation": f(wp["translation"]), "gt_wp_quaternion": f(wp["quaternion"]),
            "gt_wp_z0": f(wp["z0"]), "gt_frame_time": float(frame_time), "gt_asset": str(asset)}  # fmt: skip


def make_item(rgb: np.ndarray, mask: np.ndarray, keypoints: torch.Tensor, has_keypoints: bool, record: CropRecord,
              category: str, name: str, item_id: str, frame_index: int) -> DatasetItem:  # fmt: skip
    """The annotation part of a :class:`DatasetItem` (every reader builds its items here).

    Args:
        rgb: (S, S, 3) uint8 crop; mask: (S, S) crop mask (any dtype, the one threshold).
        keypoints: (K, 3) float32 rows (x, y NDC of the crop, visible); has_keypoints: any annotated.
        record: the crop's record (S = ``record.size``); the other arguments are the item's fields.

    Raises:
        ValueError: a crop or keypoint array whose shape does not match (naming it).
    """
    s = record.size
    if np.shape(rgb) != (s, s, 3) or np.shape(mask)[:2] != (s, s):
        raise ValueError(f"crop of size {s}: got rgb {np.shape(rgb)} and mask {np.shape(mask)}")
    if keypoints.ndim != 2 or keypoints.shape[1] != 3 or keypoints.dtype != torch.float32:
        raise ValueError(f"keypoints: expected (K, 3) float32, got {tuple(keypoints.shape)} {keypoints.dtype}")
    item: DatasetItem = {
        "image": rgb_tensor(rgb), "mask": mask_tensor(mask), "keypoints": keypoints,
        "has_keypoints": bool(has_keypoints), "crop_box": torch.tensor(record.box, dtype=torch.float32),
        "frame_size": torch.tensor(record.frame_size, dtype=torch.int64), "category": str(category),
        "name": str(name), "id": str(item_id), "frame_index": int(frame_index),
    }  # fmt: skip
    return item


def _stored_item(rgb_path, mask_path, keypoints: dict, crop: dict, category: str, name: str, item_id: str,
                 frame_index: int) -> DatasetItem:  # fmt: skip
    """:func:`make_item` from the stored files of one rendered image."""
    rec = CropRecord.from_dict(crop)
    kp, has_kp = keypoints_ndc(keypoints, rec.size)
    return make_item(read_rgb(rgb_path), read_mask(mask_path), kp, has_kp, rec, category, name, item_id,
                     frame_index)  # fmt: skip


class _Reader(torch.utils.data.Dataset):
    """What both readers share: the options, their checks and the last step of ``__getitem__``."""

    def _open(self, root, kind: str, ground_truth: bool, load_mesh: bool, transform, name: str | None) -> dict:
        """Check the options, set the attributes and return the full index (``self.index`` is filtered)."""
        if load_mesh and not ground_truth:
            raise ValueError("load_mesh=True needs ground_truth=True (the GT mesh is ground truth)")
        if transform is not None and not callable(transform):
            raise TypeError(f"transform must be callable (item -> item); got {type(transform).__name__}")
        self.root = Path(root)
        index = read_index(self.root, kind)
        names = next(iter(index.get("assets", {}).values()), {}).get("keypoint_names", index.get("keypoint_names"))
        self.keypoint_names: list[str] = list(names or [])
        self.index = index if ground_truth else {k: index[k] for k in ANNOTATION_INDEX_KEYS[kind] if k in index}
        self.ground_truth, self.load_mesh, self.transform = bool(ground_truth), bool(load_mesh), transform
        self.name = name or self.root.resolve().name
        return index

    def _finish(self, item: DatasetItem) -> DatasetItem:
        return item if self.transform is None else self.transform(item)


class RenderedCollection(_Reader):
    """A rendered collection (``vmr.data.collection`` layout), one :class:`DatasetItem` per sample.

    Args:
        root: the collection folder.
        split: "train" | "val" | "test" | "all".
        ground_truth: add the ``gt_`` entries (camera, pose time, asset); False reads none of them.
        load_mesh: also add the GT mesh (``gt_vertices``, ``gt_faces``); needs ``ground_truth``.
        assets: keep only these asset names (default all).
        transform: called on every item, returning the item to use (e.g. augmentation).
        name: the items' ``name`` (default: the folder's name).
    """

    def __init__(self, root, split: str = "train", load_mesh: bool = False, assets: list[str] | None = None,
                 ground_truth: bool = True, transform: Callable[[DatasetItem], DatasetItem] | None = None,
                 name: str | None = None):  # fmt: skip
        if split not in SPLITS + ("all",):
            raise ValueError(f"split={split!r}: expected one of {SPLITS + ('all',)}")
        index = self._open(root, "collection", ground_truth, load_mesh, transform, name)
        samples = [s for s in index["samples"] if split in ("all", s["split"])]
        if assets is not None:
            samples = [s for s in samples if s["asset"] in set(assets)]
        # without ground truth keep only what identifies a sample (no asset, no pose time)
        self.samples = samples if ground_truth else [{"id": s["id"], "split": s["split"]} for s in samples]
        self._identities = [s.get("asset") for s in samples]
        self.split = split

    def identities(self) -> list[str]:
        """Each sample's identity label (its asset's name), in sample order, with or without ground truth.

        A grouping label only (which images show the same animal), never a camera, pose or mesh:
        training may use it to group images (``TrainConfig.bases_from="identities"``). ValueError when
        the collection's index records none.
        """
        missing = sum(a is None for a in self._identities)
        if missing:
            raise ValueError(f"{self.root}: {missing} of {len(self._identities)} samples have no identity label "
                             f"('asset' in index.json); group by images instead (bases_from='images')")  # fmt: skip
        return [str(a) for a in self._identities]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> DatasetItem:
        s = self.samples[i]
        stem = self.root / "samples" / s["id"]
        meta = json.loads(Path(f"{stem}.json").read_text())
        cam = meta["camera"]
        item = _stored_item(f"{stem}.rgb.png", f"{stem}.mask.png", meta["keypoints"], cam["crop"], meta["category"],
                            self.name, s["id"], -1)  # fmt: skip
        if self.ground_truth:
            item.update(_ground_truth(cam, meta["frame_time"], meta["asset"]))
        if self.load_mesh:
            with np.load(f"{stem}.mesh.npz") as z:
                item["gt_vertices"] = torch.from_numpy(z["vertices"].astype(np.float32))
                item["gt_faces"] = torch.from_numpy(z["faces"].astype(np.int64))
        return self._finish(item)


class RenderedVideo(_Reader):
    """A ground-truth video (``vmr.data.video`` layout), one :class:`DatasetItem` per frame.

    Args: as :class:`RenderedCollection` (``root``, ``ground_truth``, ``load_mesh``, ``transform``, ``name``).
    """

    def __init__(self, root, load_mesh: bool = False, ground_truth: bool = True,
                 transform: Callable[[DatasetItem], DatasetItem] | None = None, name: str | None = None):  # fmt: skip
        self._open(root, "video", ground_truth, load_mesh, transform, name)
        frames = json.loads((self.root / "annotations.json").read_text())["frames"]
        # without ground truth keep only the annotations a real video has (keypoints, crop)
        keep = None if ground_truth else ("index", "keypoints")
        self.frames = [a if keep is None else {k: a[k] for k in keep} | {"crop": a["camera"]["crop"]} for a in frames]
        self._mesh = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def eval_frames(self) -> list[int]:
        return list(self.index["eval_frames"])

    def meshes(self) -> tuple[np.ndarray, np.ndarray]:
        """All GT meshes: vertices (N, V, 3) float32 world, faces (F, 3) int64 (needs ``ground_truth``)."""
        if not self.ground_truth:
            raise ValueError("this RenderedVideo was made with ground_truth=False: it does not read the GT meshes")
        if self._mesh is None:
            with np.load(self.root / "meshes.npz") as z:
                self._mesh = (z["vertices"].astype(np.float32), z["faces"].astype(np.int64))
        return self._mesh

    def __getitem__(self, i: int) -> DatasetItem:
        a = self.frames[i]
        crop = a["crop"] if "crop" in a else a["camera"]["crop"]
        item = _stored_item(self.root / "frames" / f"{i:05d}.png", self.root / "masks" / f"{i:05d}.png",
                            a["keypoints"], crop, self.index["category"], self.name, f"{i:05d}", i)  # fmt: skip
        if self.ground_truth:
            item.update(_ground_truth(a["camera"], a["frame_time"], self.index["asset"]))
        if self.load_mesh:
            v, f = self.meshes()
            item["gt_vertices"] = torch.from_numpy(v[i])
            item["gt_faces"] = torch.from_numpy(f)
        return self._finish(item)
