"""The one animated-mesh type every asset loader returns."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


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
