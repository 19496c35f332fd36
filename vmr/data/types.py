"""The data package's shared types: the animated mesh every asset loader returns, and the one
item format (with its collate function) every dataset reader returns."""

# No ``from __future__ import annotations`` here: TypedDict must see NotRequired[...] unquoted.
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NotRequired, TypedDict

import numpy as np
import torch

#: The splits of a rendered collection, in order (see :mod:`vmr.data.collection`).
SPLITS = ("train", "val", "test")


@dataclass
class AnimatedMesh:
    """A triangle mesh with an animation.

    Attributes:
        name: asset name, e.g. "flamingo".
        category: "bird" or "quadruped" (keypoint lists are per category).
        vertices: (V, 3) float32 base (rest) shape, +y up, facing +z where the asset allows.
        faces: (F, 3) int64, counter-clockwise seen from outside.
        vertex_colors: (V, 3) float32 in [0, 1], or None.
        face_colors: (F, 3) float32 in [0, 1], or None.
        uvs: (V, 2) float32 texture coordinates, or None.
        texture: (Ht, Wt, 3) float32 in [0, 1], or None.
        num_frames: frames of the animation (>= 1); ``frame(t)`` accepts any real t in
            [0, num_frames) and interpolates (clips loop).
        frame_fn: t -> (V, 3) float32 vertices at animation time t (frame units).
        fps: frames per second of the source animation (for sampling clips in seconds).
        topology: name of the shared topology ("ro_me_bird", "ro_me_quadruped", or the asset
            name for a topology of its own); keypoints are defined once per topology.
        meta: free-form extra information (source file, clip name, ...).
    """

    name: str
    category: str
    vertices: np.ndarray
    faces: np.ndarray
    num_frames: int
    frame_fn: Callable[[float], np.ndarray]
    vertex_colors: np.ndarray | None = None
    face_colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    texture: np.ndarray | None = None
    fps: float = 30.0
    topology: str = ""
    meta: dict = field(default_factory=dict)

    def frame(self, t: float) -> np.ndarray:
        """(V, 3) float32 vertices at animation time t (frame units, wraps around)."""
        return np.asarray(self.frame_fn(float(t) % max(self.num_frames, 1)), dtype=np.float32)


#: Keys of a :class:`DatasetItem` that carry the generator's ground truth start with this.
GT_PREFIX = "gt_"


class DatasetItem(TypedDict):
    """One image of any reader (``RenderedCollection``, ``RenderedVideo``, ``RealVideo``).

    Every value is set (no None); S is the crop side, K the category's keypoint count
    (``vmr.data.keypoints.KEYPOINT_NAMES``; 0 for a category without keypoints).

    Annotations (what a real dataset also has; always present):

    - ``image``: (3, S, S) float32 in [0, 1], display sRGB; row 0 is the top of the crop.
    - ``mask``: (1, S, S) float32 in {0, 1}: foreground (rendered: hard z-buffer coverage of the
      GT mesh at pixel centres; real: the annotation cropped, area coverage > 0.5).
    - ``keypoints``: (K, 3) float32 rows (x, y, visible): x, y in the NDC of the crop as
      ``renderers.cameras`` projects (x right, y UP, pixel centres at +-(S - 1) / S, crop edges at
      +-1: x = (2 u + 1 - S) / S, y = (S - 1 - 2 v) / S for crop pixel (u, v)), visible in {0, 1}.
      Rows of keypoints the item does not annotate are (0, 0, 0); so are all rows when
      ``has_keypoints`` is False. A row with visible 0 may still hold the point's position
      (rendered: the projection of an occluded keypoint; real: a point labelled occluded).
    - ``has_keypoints``: bool, whether the item carries keypoint annotations at all.
    - ``crop_box``: (4,) float32 (x0, y0, x1, y1), continuous edges of the square crop in
      full-frame pixels (pixel centre c at c; :class:`vmr.data.crop.CropRecord`'s ``box``).
    - ``frame_size``: (2,) int64 (H, W) of the full frame the crop came from.
    - ``category``: str, "bird" / "quadruped" / ... ("" when a real video was given none).
    - ``name``: str, the dataset's name (collection or video folder name, real video name).
    - ``id``: str, unique within the dataset (collection sample id, or the 5-digit frame number).
    - ``frame_index``: int, the frame's number in its video; -1 for a collection sample.

    Ground truth (keys starting with :data:`GT_PREFIX`; rendered data only, and only when the
    reader was made with ``ground_truth=True``):

    - ``gt_K``: (3, 3) float32 OpenCV intrinsics of the crop (pixels, centre of pixel c at c).
    - ``gt_R``: (3, 3) float32, ``gt_t``: (3,) float32: world -> camera (x right, y down, z forward),
      i.e. ``renderers.cameras.PerspectiveCamera(K, R, t, (S, S))``.
    - ``gt_wp_scale``: () float32, ``gt_wp_translation``: (2,) float32, ``gt_wp_quaternion``: (4,)
      float32 (w, x, y, z): the weak-perspective twin of that camera in NDC, linearised at depth
      ``gt_wp_z0``: () float32 (camera depth of the mesh's bounding-box centre, world units).
    - ``gt_frame_time``: float, animation time of the pose (clip frames).
    - ``gt_asset``: str, the asset rendered (e.g. "ro_me/eagle").
    - ``gt_vertices``: (V, 3) float32 world positions of the posed, normalised mesh and
      ``gt_faces``: (F, 3) int64: only with ``load_mesh=True``.
    """

    image: torch.Tensor
    mask: torch.Tensor
    keypoints: torch.Tensor
    has_keypoints: bool
    crop_box: torch.Tensor
    frame_size: torch.Tensor
    category: str
    name: str
    id: str
    frame_index: int
    gt_K: NotRequired[torch.Tensor]
    gt_R: NotRequired[torch.Tensor]
    gt_t: NotRequired[torch.Tensor]
    gt_wp_scale: NotRequired[torch.Tensor]
    gt_wp_translation: NotRequired[torch.Tensor]
    gt_wp_quaternion: NotRequired[torch.Tensor]
    gt_wp_z0: NotRequired[torch.Tensor]
    gt_frame_time: NotRequired[float]
    gt_asset: NotRequired[str]
    gt_vertices: NotRequired[torch.Tensor]
    gt_faces: NotRequired[torch.Tensor]


#: The keys every item has (annotations) and the ground-truth keys a reader may add.
ITEM_KEYS = frozenset(DatasetItem.__required_keys__)
GT_KEYS = frozenset(DatasetItem.__optional_keys__)
#: Keys whose tensors may differ in shape between the items of a batch (meshes of other assets).
RAGGED_KEYS = frozenset({"gt_vertices", "gt_faces"})


def drop_ground_truth(item: dict) -> dict:
    """A copy of ``item`` without its ground-truth (``gt_``) keys."""
    return {k: v for k, v in item.items() if not k.startswith(GT_PREFIX)}


def collate(items: Sequence[DatasetItem]) -> dict:
    """Batch items (``torch.utils.data.DataLoader(..., collate_fn=collate)``).

    Returns a dict with the items' keys: tensors stacked to (B, ...); bools, ints and floats as
    (B,) tensors (bool, int64, float32); strings as lists of B strings. ``gt_vertices`` /
    ``gt_faces`` of different shapes (several assets) stay lists of B tensors.

    Raises:
        ValueError: no items, items with different keys (e.g. one reader with ground truth and one
            without), or a key whose tensors differ in shape (naming the key and the shapes; e.g.
            keypoints of categories with different K).
    """
    if len(items) == 0:
        raise ValueError("collate: no items to batch")
    keys = set(items[0])
    for i, it in enumerate(items):
        if set(it) != keys:
            raise ValueError(f"collate: item {i} has keys differing from item 0's: "
                             f"{sorted(set(it) ^ keys)}")  # fmt: skip
    return {k: _stack(k, [it[k] for it in items]) for k in items[0]}


def _stack(key: str, values: list):
    v0 = values[0]
    if isinstance(v0, torch.Tensor):
        shapes = {tuple(v.shape) for v in values}
        if len(shapes) == 1:
            return torch.stack(values)
        if key in RAGGED_KEYS:
            return list(values)
        raise ValueError(f"collate: {key!r} has tensors of different shapes {sorted(shapes)} in one batch")
    if isinstance(v0, str):
        return list(values)
    for kind, dtype in ((bool, torch.bool), (int, torch.int64), (float, torch.float32)):
        if isinstance(v0, kind):
            return torch.tensor(values, dtype=dtype)
    raise ValueError(f"collate: {key!r} holds a {type(v0).__name__}, which has no batch form")
