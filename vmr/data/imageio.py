"""The one image / mask reader of the data package, with the one mask threshold.

- :func:`read_rgb`: any image file -> (H, W, 3) uint8 RGB (grey is replicated, alpha dropped).
- :func:`read_mask`: a mask file -> (H, W) bool by :func:`binary_mask`.
- :func:`binary_mask`: the threshold rule, also used on arrays already in memory
  (:mod:`vmr.data.crop`): True where the value is above half of full scale, i.e. bool as is,
  8- and 16-bit images (uint8, uint16) > 127 / > 32767, any other dtype (floats in [0, 1],
  integer label arrays {0, 1}) > 0.5; a colour mask
  (H, W, C) counts a pixel when any of its colour channels does (the alpha channel of grey + alpha
  and RGBA images is ignored).
- :func:`rgb_tensor` / :func:`mask_tensor`: the dataset items' tensors, (3, H, W) float32 in
  [0, 1] and (1, H, W) float32 in {0, 1}.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

#: File suffixes read as images (frame folders, background folders).
IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp")


def binary_mask(mask: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, C) mask of any dtype -> (H, W) bool by the one threshold (module docstring)."""
    m = np.asarray(mask)
    if m.ndim == 3:
        colour = m[..., :-1] if m.shape[2] in (2, 4) else m  # grey + alpha, RGB + alpha: alpha ignored
        m = colour.max(axis=2)
    if m.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W) or (H, W, C), got {m.shape}")
    if m.dtype == bool:
        return m
    if m.dtype in (np.uint8, np.uint16):  # image file formats: half of full scale
        return m > np.iinfo(m.dtype).max // 2
    return m > 0.5


def _imread(path, flags: int, what: str) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise ValueError(f"cannot read {what} {path}")
    return img


def read_rgb(path) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB; ValueError naming the file when it cannot be read."""
    return cv2.cvtColor(_imread(path, cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)


def read_mask(path) -> np.ndarray:
    """A mask file (grey, colour or 16-bit) -> (H, W) bool by :func:`binary_mask`."""
    return binary_mask(_imread(path, cv2.IMREAD_UNCHANGED, "mask"))


def read_alpha(path) -> np.ndarray | None:
    """An image file's alpha channel as an (H, W) bool mask (above half of full scale), or None when the file has
    no alpha channel or its alpha marks nothing or everything (an opaque PNG saved with alpha is not a cutout).

    Where PIL reads the header, it says whether there is an alpha channel, so an image without one is
    not decoded; a format PIL does not know is decoded by OpenCV and looked at."""
    try:
        with Image.open(path) as im:
            if "A" not in im.getbands() and "transparency" not in im.info:
                return None
    except (OSError, ValueError):
        pass  # not a format PIL reads: OpenCV decides below
    img = _imread(path, cv2.IMREAD_UNCHANGED, "image")
    if img.ndim != 3 or img.shape[2] not in (2, 4):
        return None
    alpha = binary_mask(img[..., -1])
    return alpha if alpha.any() and not alpha.all() else None


def image_size(path) -> tuple[int, int]:
    """(H, W) of an image file from its header (no decoding); ValueError when unreadable."""
    try:
        with Image.open(path) as im:
            w, h = im.size
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read image {path}: {e}") from e
    return int(h), int(w)


def rgb_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1]; concretely out[c, y, x] = rgb[y, x, c] / 255."""
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got {a.shape} {a.dtype}")
    return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1))).float().div_(255.0)


def mask_tensor(mask: np.ndarray) -> torch.Tensor:
    """(H, W) mask (any dtype, :func:`binary_mask`) -> (1, H, W) float32 in {0, 1}."""
    return torch.from_numpy(binary_mask(mask).astype(np.float32))[None]


def list_images(folder) -> list[Path]:
    """Image files (:data:`IMAGE_EXTS`, any case) directly in ``folder``, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_EXTS)
