"""Data: animated animal assets, keypoints, synthetic collections, ground-truth and real videos.

The public names below are importable from ``vmr.data`` directly; each is loaded from its
module on first use (so ``import vmr.data.types`` stays light and no import cycle can form).

- Items: :class:`DatasetItem` (the one item format), :func:`collate`, :data:`GT_PREFIX`,
  :data:`ITEM_KEYS` / :data:`GT_KEYS`, :func:`drop_ground_truth`, :data:`SPLITS`.
- Readers: :class:`RenderedCollection`, :class:`RenderedVideo`, :class:`RealVideo`, :func:`read_index`.
- Writers: :class:`CollectionConfig` / :func:`write_collection`, :class:`VideoConfig` / :func:`write_video`.
- Assets: :class:`AnimatedMesh`, :func:`load_asset`, :func:`list_assets`, :func:`normalize`,
  :data:`KEYPOINT_NAMES`, :func:`keypoints_for`, :func:`flip_permutation`.
- Crops and images: :class:`CropRecord`, :func:`crop_pixels_to_ndc`,
  :func:`ndc_to_crop_pixels`, :func:`read_rgb`, :func:`read_mask`, :func:`binary_mask`,
  :func:`srgb_from_linear`, :func:`linear_from_srgb`, :func:`make_background_source`.
- Data root: :func:`resolve_data_root`, :data:`DATA_ENV` ("VMR_DATA").
"""

from __future__ import annotations

import importlib

# No export may be named like a submodule: importing ``vmr.data.X`` sets the package attribute X.
_EXPORTS = {
    "vmr.data.types": ("AnimatedMesh", "DatasetItem", "GT_KEYS", "GT_PREFIX", "ITEM_KEYS", "SPLITS", "collate",
                       "drop_ground_truth"),
    "vmr.data.dataset": ("RenderedCollection", "RenderedVideo", "read_index"),
    "vmr.data.realvideo": ("RealVideo",),
    "vmr.data.collection": ("CollectionConfig", "write_collection"),
    "vmr.data.video": ("VideoConfig", "write_video"),
    "vmr.data.registry": ("list_assets", "load_asset"),
    "vmr.data.assets": ("normalize",),
    "vmr.data.keypoints": ("KEYPOINT_NAMES", "flip_permutation", "keypoints_for"),
    "vmr.data.crop": ("CropRecord", "crop_pixels_to_ndc", "ndc_to_crop_pixels"),
    "vmr.data.imageio": ("binary_mask", "read_mask", "read_rgb"),
    "vmr.data.srgb": ("linear_from_srgb", "srgb_from_linear"),
    "vmr.data.backgrounds": ("make_background_source",),
    "vmr.data.data_root": ("DATA_ENV", "resolve_data_root"),
}  # fmt: skip
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'vmr.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
