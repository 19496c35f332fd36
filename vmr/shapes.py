"""Shapes the project builds itself (no download, no ``../shared``)."""

from __future__ import annotations

import numpy as np
import trimesh


def default_target(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The default ``vmr fit`` target: a smooth, coloured, star-shaped "bean" with a head-like bump.

    Returns verts (V, 3) float32 (radius about 1, +y up), faces (F, 3) int64 (CCW outward),
    vertex colours (V, 3) float32 in [0, 1].
    """
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    radius = (
        0.78
        + 0.22 * x * x  # elongated along x (a body)
        - 0.12 * y * y  # flattened top and bottom
        + 0.18 * np.exp(-((x - 0.8) ** 2 + (y - 0.45) ** 2 + z**2) / 0.08)  # a head
        + 0.06 * np.sin(3 * np.arctan2(z, x)) * (1 - y * y)  # gentle ridges
    )
    verts = (d * radius[:, None]).astype(np.float32)
    colours = np.stack(
        (0.55 + 0.4 * x, 0.45 + 0.35 * np.sin(4 * y + 1.0), 0.5 + 0.4 * z * (y > -0.2)), axis=1
    ).clip(0, 1)
    return verts, np.asarray(m.faces, dtype=np.int64), colours.astype(np.float32)


def icosphere(subdivisions: int = 3, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """trimesh's icosphere: verts (V, 3) float32, faces (F, 3) int64, CCW outward."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.int64)


def normalize_to_unit_sphere(verts: np.ndarray) -> np.ndarray:
    """verts (V, 3) -> (V, 3) float32: the bounding box's centre moved to the origin and the farthest
    vertex to distance 1. Concretely, ``out = (verts - c) / max_i |verts_i - c|`` with c the box centre."""
    v = np.asarray(verts, dtype=np.float64)
    v = v - (v.max(0) + v.min(0)) / 2
    radius = np.linalg.norm(v, axis=1).max()
    if not radius > 0:
        raise ValueError(f"verts: all {len(v)} vertices coincide; the mesh has no extent to normalise")
    return (v / radius).astype(np.float32)
