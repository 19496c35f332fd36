"""Foreground segmentation for videos without mask files (``vmr train-segmenter``; used by ``vmr adapt``).

- :class:`Segmenter` (protocol): ``__call__(image (H, W, 3) uint8) -> mask (H, W) bool``.
- :class:`SegNet` / :class:`SegNetConfig`: the small U-Net; :class:`NetSegmenter`: it run on a frame.
- :func:`train_segmenter`, :func:`load_segmenter`, :func:`evaluate_segmenter`: training, loading, val IoU.
- :func:`masks_from_segmenter`: masks of a list of frames; :func:`write_segmenter_masks`: the masks of a
  video file or frame folder written as PNGs a :class:`vmr.data.RealVideo` reads as its ``masks`` folder.
- :func:`add_train_segmenter_command`: the CLI hook.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .cli import add_train_segmenter_command
from .model import NetSegmenter, Segmenter, SegNet, SegNetConfig, check_frame
from .train import TrainSegmenterConfig, evaluate_segmenter, load_segmenter, train_segmenter

__all__ = ["NetSegmenter", "SegNet", "SegNetConfig", "Segmenter", "TrainSegmenterConfig", "add_train_segmenter_command",
           "evaluate_segmenter", "iter_masks", "load_segmenter", "masks_from_segmenter", "train_segmenter",
           "write_segmenter_masks"]  # fmt: skip


def masks_from_segmenter(frames: Iterable[np.ndarray], segmenter) -> list[np.ndarray]:
    """Masks of ``frames`` (each (H, W, 3) uint8) by ``segmenter``: a list of (H, W) bool, one per frame.

    Raises TypeError when ``segmenter`` is not callable, or naming the frame index when a frame or
    the mask returned for it has the wrong type or shape.
    """
    return list(iter_masks(frames, segmenter))


def iter_masks(frames: Iterable[np.ndarray], segmenter) -> Iterator[np.ndarray]:
    """As :func:`masks_from_segmenter`, one mask at a time (frames are read as the masks are consumed)."""
    if not callable(segmenter):
        raise TypeError(f"segmenter must be callable (image -> mask), got {type(segmenter).__name__}")
    for i, frame in enumerate(frames):
        try:
            frame = check_frame(frame)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"frame {i}: {exc}") from None
        mask = np.asarray(segmenter(frame))
        if mask.shape != frame.shape[:2]:
            raise ValueError(f"frame {i}: segmenter returned a mask of shape {mask.shape}, expected {frame.shape[:2]}")
        yield mask.astype(bool)


def _read_frames(video) -> tuple[list[str], Iterable[np.ndarray]]:
    """(names, frames (H, W, 3) uint8) of a frame folder (names: file stems) or a video file (names: 00000, ...)."""
    from vmr.data.imageio import list_images, read_rgb

    video = Path(video)
    if video.is_dir():
        files = list_images(video)
        if not files:
            raise ValueError(f"--video {video}: no images in the folder")
        return [f.stem for f in files], (read_rgb(f) for f in files)
    if not video.is_file():
        raise FileNotFoundError(f"--video {video}: no such file or folder")
    import cv2

    cap = cv2.VideoCapture(str(video))
    frames = []
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not frames:
        raise ValueError(f"--video {video}: no frames could be read")
    return [f"{i:05d}" for i in range(len(frames))], frames


def write_segmenter_masks(video, segmenter, folder) -> Path:
    """Segment every frame of ``video`` (a frame folder or a video file) and write ``folder/NAME.png``
    (0 / 255, NAME: the frame's file stem, or its 5-digit index for a video file, so sorted order is frame
    order); returns ``folder``, ready to pass as ``RealVideo(video, folder)``."""
    import cv2

    names, frames = _read_frames(video)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, mask in zip(names, iter_masks(frames, segmenter), strict=True):
        if not cv2.imwrite(str(folder / f"{name}.png"), mask.astype(np.uint8) * 255):
            raise OSError(f"could not write {folder / f'{name}.png'}")
    return folder
