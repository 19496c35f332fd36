"""A small synthetic video on disk for the adaptation tests: an ellipse drifting across a textured frame."""

from pathlib import Path

import cv2
import numpy as np

H, W = 72, 96  # a non-square frame


def write_video(folder, n: int, names=None) -> tuple[Path, Path, list[str]]:
    """Write ``folder/frames/{name}.png`` and ``folder/masks/{name}.png`` for n frames; returns (frames, masks, names)."""
    folder = Path(folder)
    frames, masks = folder / "frames", folder / "masks"
    frames.mkdir(parents=True, exist_ok=True)
    masks.mkdir(parents=True, exist_ok=True)
    names = list(names) if names is not None else [f"{i:05d}" for i in range(n)]
    yy, xx = np.mgrid[0:H, 0:W]
    for i, name in enumerate(names):
        img = np.zeros((H, W, 3), np.uint8)
        img[..., 0] = (60 + 40 * np.sin(xx / 7.0)).astype(np.uint8)
        img[..., 1] = (90 + 30 * np.cos(yy / 5.0)).astype(np.uint8)
        img[..., 2] = 120
        mask = np.zeros((H, W), np.uint8)
        centre = (40 + 3 * i, 36 + i)
        cv2.ellipse(mask, centre, (22, 14), 10 * i, 0, 360, 255, -1)
        body = mask > 0
        img[body] = (np.stack((200 + 0 * xx, 80 + xx % 40, 40 + yy % 60), -1)[body]).astype(np.uint8)
        cv2.imwrite(str(frames / f"{name}.png"), img[..., ::-1])
        cv2.imwrite(str(masks / f"{name}.png"), mask)
    return frames, masks, names
