"""Real videos with per-frame masks (and optional keypoints), cropped by the project's one rule.

Inputs:

- frames: a video file (read with OpenCV) or a folder of images (sorted by name);
- masks: a folder of PNGs, one per frame (DAVIS layout: ``JPEGImages/480p/SEQ/00000.jpg`` with
  ``Annotations/480p/SEQ/00000.png``, values {0, 255}); matched to frames by file stem when the
  frames are a folder, by sorted order when they are a video file;
- keypoints (optional): a folder of Labelme JSON files, one per frame, matched by stem
  (``{"shapes": [{"label": "beak", "points": [[x, y]], "shape_type": "point"}, ...]}``; a shape
  with a ``"visible": false`` or ``"flags": {"occluded": true}`` entry counts as invisible).

Each item is one frame cropped with :mod:`vmr.data.crop` (padded square around the mask's
bounding box, resized to S), as a :class:`vmr.data.types.DatasetItem` (the format of the
rendered readers, without ground truth): keypoints (K, 3) in the crop's NDC, all zero with
``has_keypoints`` False for a frame without a keypoint file; K is the length of
``keypoint_names`` (given, else the category's list, else the labels of the first keypoint file).

Problems and how they are handled (``on_error``):

- frame/mask count mismatch, mask missing for a frame, mask of another size than its frame,
  empty mask: ``on_error="raise"`` (default) raises ``ValueError`` naming the frame;
  ``on_error="skip"`` drops those frames and lists them in ``dataset.skipped`` as
  ``(frame_index, reason)``. A video with no usable frame always raises.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import torch

from vmr.data.crop import DEFAULT_PADDING, CropRecord, crop_pixels_to_ndc, mask_bbox, record_for_bbox
from vmr.data.data_root import resolve_data_root
from vmr.data.dataset import make_item
from vmr.data.imageio import IMAGE_EXTS, image_size, list_images, read_mask, read_rgb
from vmr.data.keypoints import KEYPOINT_NAMES
from vmr.data.types import DatasetItem

#: Categories of the DAVIS 2016 sequences that show one animal (``RealVideo.davis``'s default).
DAVIS_CATEGORIES = {
    "bear": "quadruped", "blackswan": "bird", "camel": "quadruped", "cows": "quadruped", "dog": "quadruped",
    "dog-agility": "quadruped", "elephant": "quadruped", "flamingo": "bird", "goat": "quadruped",
    "horsejump-high": "quadruped", "horsejump-low": "quadruped", "mallard-fly": "bird", "mallard-water": "bird",
    "rhino": "quadruped",
}  # fmt: skip


def read_video(path) -> list[np.ndarray]:
    """All frames of a video file as (H, W, 3) uint8 RGB."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"cannot open video {path}")
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        raise ValueError(f"video {path} has no readable frame")
    return frames


def read_labelme(path, names: list[str] | None = None) -> tuple[list[str], np.ndarray]:
    """A Labelme JSON -> (names, (K, 3) float32 [u, v, visible] in full-frame pixels).

    Points whose label is not in ``names`` are ignored; names without a point get (0, 0, 0).
    With ``names=None`` the file's own point labels are used in file order.
    """
    data = json.loads(Path(path).read_text())
    pts = {}
    for sh in data.get("shapes", []):
        if sh.get("shape_type", "point") != "point" or not sh.get("points"):
            continue
        vis = bool(sh.get("visible", True)) and not (sh.get("flags") or {}).get("occluded", False)
        x, y = sh["points"][0][:2]
        pts[sh["label"]] = (float(x), float(y), 1.0 if vis else 0.0)
    if names is None:
        names = list(pts)
    out = np.zeros((len(names), 3), np.float32)
    for i, n in enumerate(names):
        if n in pts:
            out[i] = pts[n]
    return names, out


class RealVideo(torch.utils.data.Dataset):
    """A real video with masks, one cropped frame per item (see the module docstring).

    Args:
        frames: video file or folder of frame images.
        masks: folder of mask PNGs.
        keypoints: folder of Labelme JSON files, or None.
        keypoint_names: the keypoint order (default: the category's list, else the labels of the
            first JSON file, in order; none without either).
        size: S of the square crops.
        padding: crop padding fraction (the project's rule, 0.15).
        on_error: "raise" or "skip" (see the module docstring).
        skip_hint: how the caller drops bad frames, appended to the "raise" error (a command names its flag).
        name: a name for reports (default: the frames' folder or file stem).
        category: the animal's category ("bird", "quadruped"; "" = unknown): the items' ``category``
            and the default keypoint list.
        transform: called on every item (a :class:`~vmr.data.types.DatasetItem`), returning the item to use.
    """

    def __init__(self, frames, masks, keypoints=None, keypoint_names: list[str] | None = None, size: int = 128,
                 padding: float = DEFAULT_PADDING, on_error: str = "raise", name: str | None = None,
                 category: str = "", transform=None,
                 skip_hint: str = "pass on_error='skip' to drop such frames"):  # fmt: skip
        if on_error not in ("raise", "skip"):
            raise ValueError(f"on_error={on_error!r}: expected 'raise' or 'skip'")
        if category and category not in KEYPOINT_NAMES:
            raise ValueError(f"category={category!r}: expected one of {sorted(KEYPOINT_NAMES)} or ''")
        if transform is not None and not callable(transform):
            raise TypeError(f"transform must be callable (item -> item); got {type(transform).__name__}")
        self.size, self.padding, self.on_error, self.skip_hint = int(size), float(padding), on_error, skip_hint
        self.category, self.transform = category, transform
        frames, masks = Path(frames), Path(masks)
        self.name = name or frames.stem
        self.skipped: list[tuple[int, str]] = []
        if not masks.is_dir():
            raise FileNotFoundError(f"mask folder {masks} does not exist")
        mask_files = sorted(masks.glob("*.png"))
        if frames.is_dir():
            self._video = None
            frame_files = list_images(frames)
            if not frame_files:
                raise ValueError(f"no images ({', '.join(IMAGE_EXTS)}) in frame folder {frames}")
            by_stem = {m.stem: m for m in mask_files}
            pairs = [(f, by_stem.get(f.stem)) for f in frame_files]
            extra = sorted(set(by_stem) - {f.stem for f in frame_files})
            if extra:
                self._problem(-1, f"{len(extra)} mask(s) without a frame in {frames} (e.g. {extra[0]}.png)")
        elif frames.is_file():
            self._video = read_video(frames)
            frame_files = list(range(len(self._video)))
            if len(mask_files) != len(frame_files):
                self._problem(-1, f"video {frames} has {len(frame_files)} frames but {masks} has "
                                  f"{len(mask_files)} masks")  # fmt: skip
            pairs = [(i, mask_files[i] if i < len(mask_files) else None) for i in frame_files]
        else:
            raise FileNotFoundError(f"frames {frames}: neither a video file nor a folder")
        kp_dir = Path(keypoints) if keypoints is not None else None
        if kp_dir is not None and not kp_dir.is_dir():
            raise FileNotFoundError(f"keypoint folder {kp_dir} does not exist")
        if keypoint_names is None and category:
            keypoint_names = KEYPOINT_NAMES[category]
        if keypoint_names is None and kp_dir is not None:
            first = sorted(kp_dir.glob("*.json"))
            keypoint_names = read_labelme(first[0])[0] if first else []
        self.keypoint_names: list[str] = list(keypoint_names or [])
        self._items = []  # (frame index, frame source, mask path, keypoint json or None, bbox)
        for idx, (src, mpath) in enumerate(pairs):
            if mpath is None:
                self._problem(idx, f"frame {idx} ({src}) has no mask in {masks}")
                continue
            m = read_mask(mpath)
            hw = self._video[idx].shape[:2] if self._video is not None else image_size(src)
            if m.shape != hw:
                self._problem(idx, f"frame {idx}: mask {mpath.name} is {m.shape[1]}x{m.shape[0]} but the frame is "
                                   f"{hw[1]}x{hw[0]}")  # fmt: skip
                continue
            if not m.any():
                self._problem(idx, f"frame {idx}: mask {mpath.name} is empty")
                continue
            kp = None
            if kp_dir is not None:
                stem = src.stem if isinstance(src, Path) else mpath.stem
                cand = kp_dir / f"{stem}.json"
                kp = cand if cand.exists() else None
            self._items.append((idx, src, mpath, kp, mask_bbox(m), hw))
        if not self._items:
            raise ValueError(f"{self.name}: no usable frame (problems: {[r for _, r in self.skipped][:3]})")
        if self.skipped:
            warnings.warn(f"{self.name}: skipped {len(self.skipped)} frame(s): {self.skipped[0][1]}", stacklevel=2)

    def _problem(self, idx: int, reason: str) -> None:
        if self.on_error == "raise":
            raise ValueError(f"{reason} ({self.skip_hint})")
        self.skipped.append((idx, reason))

    @classmethod
    def davis(cls, sequence: str, data_root=None, category: str | None = None, **kwargs) -> RealVideo:
        """A DAVIS 2016 480p sequence under ``<data root>/davis2016`` (no keypoints).

        The data root is :func:`vmr.data.data_root.resolve_data_root`'s (``data_root``, else
        ``VMR_DATA``, else ``../shared/data``); ``category`` defaults to :data:`DAVIS_CATEGORIES`'s.
        """
        if category is None:
            if sequence not in DAVIS_CATEGORIES:
                raise ValueError(f"DAVIS sequence {sequence!r} has no known category; pass category='bird' or "
                                 f"'quadruped' (known: {sorted(DAVIS_CATEGORIES)})")  # fmt: skip
            category = DAVIS_CATEGORIES[sequence]
        base = resolve_data_root(data_root) / "davis2016"
        frames = base / "JPEGImages" / "480p" / sequence
        if not frames.is_dir():
            have = sorted(p.name for p in (base / "JPEGImages" / "480p").glob("*") if p.is_dir())
            raise FileNotFoundError(f"DAVIS sequence {sequence!r} not found at {frames} (available: {have})")
        return cls(frames, base / "Annotations" / "480p" / sequence, name=sequence, category=category, **kwargs)

    def __len__(self) -> int:
        return len(self._items)

    @property
    def frame_indices(self) -> list[int]:
        return [it[0] for it in self._items]

    def record(self, i: int) -> CropRecord:
        """The crop record of item i."""
        _, _, _, _, bbox, hw = self._items[i]
        return record_for_bbox(bbox, self.size, hw, self.padding)

    def full_frame(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Item i's uncropped (H, W, 3) uint8 RGB frame and (H, W) bool mask."""
        idx, src, mpath = self._items[i][:3]
        img = self._video[idx] if self._video is not None else read_rgb(src)
        return img, read_mask(mpath)

    def __getitem__(self, i: int) -> DatasetItem:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} frames")
        i = i % len(self)
        idx, _, _, kp_path, _, _ = self._items[i]
        img, mask = self.full_frame(i)
        rec = self.record(i)
        kp = np.zeros((len(self.keypoint_names), 3), np.float32)
        if kp_path is not None:
            _, kp = read_labelme(kp_path, self.keypoint_names)
            present = (kp[:, 2] > 0) | (kp[:, :2] != 0).any(1)
            kp[:, :2] = np.where(present[:, None], crop_pixels_to_ndc(rec.to_crop(kp[:, :2]), self.size), 0.0)
        item = make_item(rec.crop_image(img, border="constant"), rec.crop_mask(mask), torch.from_numpy(kp),
                         kp_path is not None, rec, self.category, self.name, f"{idx:05d}", idx)  # fmt: skip
        return item if self.transform is None else self.transform(item)
