"""The one crop rule of the project: a padded square around the object's bounding box, resized to S.

Used by the rendered collections, the ground-truth videos and the real videos alike, so a
network never sees two framings of the same thing.

Pixel convention (the same as ``renderers.cameras``): the centre of pixel column c is u = c,
so pixel c covers [c - 0.5, c + 0.5]. A box is given by its continuous edges
``(x0, y0, x1, y1)`` in full-frame pixels; an S x S crop maps the box edge x0 to the crop edge
-0.5 and x1 to S - 0.5::

    u_crop = (u_frame - x0) * scale - 0.5,      scale = S / (x1 - x0)

Rule (:func:`crop_box`): take the tight box of the mask (or of a continuous silhouette, e.g. the
projected vertices of a mesh, whose bounding box equals its silhouette's), make it square with
side ``max(w, h) * (1 + 2 * padding)`` about the same centre (padding 0.15 each side by default).
Optional jitter (``scale_jitter`` multiplies the side, ``shift_jitter`` moves the centre, in
units of the side) lets training data vary the framing; the defaults (no jitter) are the
evaluation framing. The box may extend past the frame; pixels outside are filled according to
``border`` ("constant": zeros, "reflect", "replicate").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vmr.data.imageio import binary_mask

DEFAULT_PADDING = 0.15
BORDERS = {"constant": cv2.BORDER_CONSTANT, "reflect": cv2.BORDER_REFLECT_101, "replicate": cv2.BORDER_REPLICATE}


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float]:
    """(H, W) mask (any dtype, thresholded by :func:`vmr.data.imageio.binary_mask`) -> continuous edges
    (x0, y0, x1, y1).

    Raises ValueError on an empty mask or one that is not 2-D.
    """
    m = binary_mask(mask)
    ys, xs = np.nonzero(m)
    if xs.size == 0:
        raise ValueError(f"mask of shape {m.shape} is empty (no foreground pixel); cannot crop around it")
    return float(xs.min()) - 0.5, float(ys.min()) - 0.5, float(xs.max()) + 0.5, float(ys.max()) + 0.5


def crop_pixels_to_ndc(uv: np.ndarray, size: int) -> np.ndarray:
    """(..., 2) crop pixel (u right, v down; centre of pixel c at c) -> (..., 2) float32 NDC of the crop.

    The rasterizer's convention (``renderers.cameras``) for an S x S image: x right, y up,
    crop edges at -1 and +1; concretely x = (2 u + 1 - S) / S and y = (S - 1 - 2 v) / S.
    """
    p = np.asarray(uv, dtype=np.float64)
    s = float(size)
    return np.stack(((2 * p[..., 0] + 1 - s) / s, (s - 1 - 2 * p[..., 1]) / s), axis=-1).astype(np.float32)


def ndc_to_crop_pixels(xy: np.ndarray, size: int) -> np.ndarray:
    """(..., 2) crop NDC -> (..., 2) float64 crop pixels; the inverse of :func:`crop_pixels_to_ndc`."""
    p = np.asarray(xy, dtype=np.float64)
    s = float(size)
    return np.stack(((p[..., 0] * s + s - 1) / 2, (s - 1 - p[..., 1] * s) / 2), axis=-1)


def crop_box(
    bbox: tuple[float, float, float, float],
    padding: float = DEFAULT_PADDING,
    scale_jitter: float = 1.0,
    shift_jitter: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float, float, float]:
    """Tight box edges (x0, y0, x1, y1) -> the padded square crop box (x0, y0, x1, y1).

    Args:
        bbox: continuous edges of the tight box in full-frame pixels (see :func:`mask_bbox`).
        padding: fraction of the longer side added on each side (>= 0).
        scale_jitter: factor on the square's side (1 = none).
        shift_jitter: (dx, dy) shift of the centre in units of the square's side.
    """
    x0, y0, x1, y1 = (float(v) for v in bbox)
    w, h = x1 - x0, y1 - y0
    if not (w > 0 and h > 0):
        raise ValueError(f"bbox {bbox}: expected x1 > x0 and y1 > y0 (an empty object cannot be cropped)")
    if padding < 0:
        raise ValueError(f"padding={padding}: expected >= 0")
    if scale_jitter <= 0:
        raise ValueError(f"scale_jitter={scale_jitter}: expected > 0")
    side = max(w, h) * (1.0 + 2.0 * padding) * scale_jitter
    cx = 0.5 * (x0 + x1) + shift_jitter[0] * side
    cy = 0.5 * (y0 + y1) + shift_jitter[1] * side
    return cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2


@dataclass(frozen=True)
class CropRecord:
    """Where an S x S crop came from.

    Attributes:
        box: (x0, y0, x1, y1) continuous edges of the square in full-frame pixels.
        size: S, the crop's side in pixels.
        frame_size: (H, W) of the full frame.
    """

    box: tuple[float, float, float, float]
    size: int
    frame_size: tuple[int, int]

    @property
    def scale(self) -> float:
        """Crop pixels per full-frame pixel."""
        return self.size / (self.box[2] - self.box[0])

    def affine(self) -> np.ndarray:
        """(2, 3) float64 matrix taking full-frame pixel coordinates to crop pixel coordinates."""
        s = self.scale
        return np.array([[s, 0.0, -self.box[0] * s - 0.5], [0.0, s, -self.box[1] * s - 0.5]])

    def to_crop(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) full-frame (u, v) -> (..., 2) crop (u, v); extra trailing columns pass through."""
        p = np.array(points, dtype=np.float64, copy=True)
        s = self.scale
        p[..., 0] = (p[..., 0] - self.box[0]) * s - 0.5
        p[..., 1] = (p[..., 1] - self.box[1]) * s - 0.5
        return p

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) crop (u, v) -> (..., 2) full-frame (u, v); the inverse of :meth:`to_crop`."""
        p = np.array(points, dtype=np.float64, copy=True)
        s = self.scale
        p[..., 0] = (p[..., 0] + 0.5) / s + self.box[0]
        p[..., 1] = (p[..., 1] + 0.5) / s + self.box[1]
        return p

    def crop_intrinsics(self, K: np.ndarray) -> np.ndarray:
        """(3, 3) intrinsics of the full frame -> those of the crop (render the crop directly)."""
        a = np.eye(3)
        a[:2] = self.affine()
        return a @ np.asarray(K, dtype=np.float64)

    def crop_image(self, image: np.ndarray, border: str = "constant", interpolation: str = "linear") -> np.ndarray:
        """(H, W[, C]) full-frame image -> (S, S[, C]) crop of the same dtype.

        ``interpolation`` "linear" (images; pre-blurred when shrinking, against aliasing) or
        "nearest" (label maps).
        """
        img = np.asarray(image)
        if img.shape[:2] != tuple(self.frame_size):
            raise ValueError(f"image of shape {img.shape} does not match the record's frame_size {self.frame_size}")
        if border not in BORDERS:
            raise ValueError(f"border={border!r}: expected one of {sorted(BORDERS)}")
        flag = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}.get(interpolation)
        if flag is None:
            raise ValueError(f"interpolation={interpolation!r}: expected 'linear' or 'nearest'")
        src = img
        if interpolation == "linear" and self.scale < 0.7:
            sigma = 0.45 / self.scale
            src = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101)
        out = cv2.warpAffine(
            src, self.affine(), (self.size, self.size), flags=flag, borderMode=BORDERS[border], borderValue=0
        )
        return out.reshape(self.size, self.size, *img.shape[2:])

    def crop_mask(self, mask: np.ndarray) -> np.ndarray:
        """(H, W) mask -> (S, S) bool mask (area-weighted coverage > 0.5)."""
        m = binary_mask(mask).astype(np.float32)
        return self.crop_image(m, border="constant", interpolation="linear") > 0.5

    def uncrop_mask(self, mask_crop: np.ndarray) -> np.ndarray:
        """(S, S) crop mask -> (H, W) bool full-frame mask (zero outside the box)."""
        m = binary_mask(mask_crop).astype(np.float32)
        if m.shape != (self.size, self.size):
            raise ValueError(f"mask of shape {m.shape}: expected ({self.size}, {self.size})")
        inv = cv2.invertAffineTransform(self.affine())
        h, w = self.frame_size
        out = cv2.warpAffine(m, inv, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out > 0.5

    def to_dict(self) -> dict:
        return {"box": [float(v) for v in self.box], "size": int(self.size), "frame_size": list(self.frame_size),
                "scale": self.scale}  # fmt: skip

    @staticmethod
    def from_dict(d: dict) -> CropRecord:
        return CropRecord(tuple(float(v) for v in d["box"]), int(d["size"]), tuple(int(v) for v in d["frame_size"]))


def record_for_bbox(bbox, size: int, frame_size: tuple[int, int], padding: float = DEFAULT_PADDING,
                    scale_jitter: float = 1.0, shift_jitter=(0.0, 0.0)) -> CropRecord:  # fmt: skip
    """The crop record of the padded square around a tight box (see :func:`crop_box`)."""
    if int(size) < 1:
        raise ValueError(f"size={size}: expected a positive crop side in pixels")
    box = crop_box(bbox, padding, scale_jitter, shift_jitter)
    return CropRecord(box, int(size), (int(frame_size[0]), int(frame_size[1])))


def record_for_mask(mask: np.ndarray, size: int, padding: float = DEFAULT_PADDING, **jitter) -> CropRecord:
    """The crop record of a full-frame mask (H, W); ValueError when the mask is empty."""
    m = binary_mask(mask)
    return record_for_bbox(mask_bbox(m), size, m.shape, padding, **jitter)


def crop(image: np.ndarray, mask: np.ndarray, size: int, padding: float = DEFAULT_PADDING,
         border: str = "constant") -> tuple[np.ndarray, np.ndarray, CropRecord]:  # fmt: skip
    """Crop a full-frame image (H, W, C) and mask (H, W) by the project's rule.

    Returns:
        (image crop (S, S, C) same dtype, mask crop (S, S) bool, :class:`CropRecord`).
    Raises:
        ValueError: empty mask, or image and mask of different sizes.
    """
    img = np.asarray(image)
    m = binary_mask(mask)
    if img.shape[:2] != m.shape:
        raise ValueError(f"image of shape {img.shape} and mask of shape {m.shape} differ in size")
    rec = record_for_mask(m, size, padding)
    return rec.crop_image(img, border=border), rec.crop_mask(m), rec
