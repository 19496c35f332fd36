"""Mesh helpers shared by every asset loader: winding, orientation, normalisation, frame tracks.

The loaders (``threejs``, ``gltf``, ``static``, ``procedural``) decode their files and end with
:func:`finish_mesh`, which builds the :class:`~vmr.data.types.AnimatedMesh` in the asset's own
units the same way for all (winding, names, provenance, checks); the registry then calls
:func:`reorient` with the per-family rotation so that every asset is +y up, head toward +z.
:func:`normalize` (centre + unit radius) is a separate, explicit step so raw units stay
available (``mesh.meta["units_scale"]`` records what a normalisation did).

Conventions (all functions): vertices ``(V, 3)`` float32, faces ``(F, 3)`` int64, counter-clockwise
seen from outside, i.e. the right-hand normal ``cross(v1 - v0, v2 - v0)`` points out of the body.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vmr.data.types import AnimatedMesh


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a triangle mesh (divergence theorem).

    Args:
        vertices: (V, 3) float.
        faces: (F, 3) int.

    Returns:
        sum over faces of det([v0, v1, v2]) / 6. Positive when the faces are counter-clockwise
        seen from outside (outward normals); concretely a unit cube with outward CCW faces gives +1.
        Meaningful for open or self-intersecting meshes too as long as the surface mostly encloses
        a volume (the sign is then the majority orientation).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    v = v - v.mean(axis=0)  # translation-invariant only for closed meshes; centring keeps open ones sane
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def flip_faces(faces: np.ndarray) -> np.ndarray:
    """(F, 3) int64 faces with the winding reversed (swap the last two indices)."""
    return np.ascontiguousarray(np.asarray(faces, dtype=np.int64)[:, [0, 2, 1]])


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, bool]:
    """Return (faces, flipped): faces reversed when the signed volume is negative."""
    if signed_volume(vertices, faces) < 0:
        return flip_faces(faces), True
    return np.asarray(faces, dtype=np.int64), False


def rotation_matrix(axis: str, degrees: float) -> np.ndarray:
    """(3, 3) float64 right-handed rotation about ``axis`` in {"x", "y", "z"} by ``degrees``."""
    t = np.deg2rad(degrees)
    c, s = np.cos(t), np.sin(t)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    raise ValueError(f"axis must be one of 'x', 'y', 'z'; got {axis!r}")


def transform_mesh(mesh: AnimatedMesh, matrix: np.ndarray, note: str = "") -> AnimatedMesh:
    """Apply a linear map (3, 3) to the rest shape and every frame; keeps faces CCW-outward.

    A reflection (det < 0) reverses the winding, so the faces are flipped back in that case.
    The returned mesh records the matrix in ``meta["transforms"]``.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"matrix must have shape (3, 3); got {m.shape}")
    mt = m.T.astype(np.float32)
    inner = mesh.frame_fn
    faces = flip_faces(mesh.faces) if np.linalg.det(m) < 0 else mesh.faces

    def frame_fn(t: float) -> np.ndarray:
        return np.asarray(inner(t), dtype=np.float32) @ mt

    meta = dict(mesh.meta)
    meta["transforms"] = list(meta.get("transforms", [])) + [{"matrix": m.tolist(), "note": note}]
    return dataclasses.replace(mesh, vertices=mesh.vertices @ mt, faces=faces, frame_fn=frame_fn, meta=meta)


def reorient(mesh: AnimatedMesh, rotation: np.ndarray | None, note: str = "") -> AnimatedMesh:
    """Rotate an asset into the project frame (+y up, head toward +z); ``None`` = already there."""
    if rotation is None:
        return mesh
    return transform_mesh(mesh, rotation, note=note)


def normalize(mesh: AnimatedMesh, radius: float = 1.0) -> AnimatedMesh:
    """Centre the rest shape's bounding box at the origin and scale it to ``radius``.

    The same similarity (shift, scale) is applied to every frame, so the animation stays
    consistent; concretely max_i |vertices[i]| == radius afterwards. ``meta["units_scale"]``
    is the factor applied (raw = normalized / units_scale + units_offset).
    """
    v = mesh.vertices.astype(np.float64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    r = float(np.linalg.norm(v - centre, axis=1).max())
    if r <= 0:
        raise ValueError(f"mesh {mesh.name!r} is degenerate (all vertices coincide)")
    s = radius / r
    inner = mesh.frame_fn
    c32 = centre.astype(np.float32)

    def frame_fn(t: float) -> np.ndarray:
        return ((np.asarray(inner(t), dtype=np.float32) - c32) * np.float32(s)).astype(np.float32)

    meta = dict(mesh.meta)
    meta["units_scale"] = s * float(meta.get("units_scale", 1.0))
    meta["units_offset"] = centre.tolist()
    return dataclasses.replace(mesh, vertices=((v - centre) * s).astype(np.float32), frame_fn=frame_fn, meta=meta)


def looping_track(frames: np.ndarray) -> Callable[[float], np.ndarray]:
    """t -> linear interpolation of ``frames`` (K, V, 3) at frame time t, looping K-1 -> 0."""
    frames = np.asarray(frames, dtype=np.float32)
    k = frames.shape[0]

    def frame_fn(t: float) -> np.ndarray:
        t = float(t) % k
        i = int(np.floor(t))
        a = np.float32(t - i)
        j = (i + 1) % k
        if a == 0:
            return frames[i].copy()
        return (1 - a) * frames[i] + a * frames[j]

    return frame_fn


def check_mesh(mesh: AnimatedMesh) -> None:
    """Raise ValueError naming the field when a loader produced an inconsistent mesh."""
    v, f = mesh.vertices, mesh.faces
    if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float32:
        raise ValueError(f"{mesh.name}: vertices must be (V, 3) float32; got {v.shape} {v.dtype}")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype != np.int64:
        raise ValueError(f"{mesh.name}: faces must be (F, 3) int64; got {f.shape} {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{mesh.name}: face indices out of range [0, {len(v)}): min {f.min()}, max {f.max()}")
    for key, n in (("vertex_colors", len(v)), ("face_colors", len(f)), ("uvs", len(v))):
        a = getattr(mesh, key)
        if a is not None and a.shape[0] != n:
            raise ValueError(f"{mesh.name}: {key} must have {n} rows; got {a.shape}")
    if mesh.num_frames < 1:
        raise ValueError(f"{mesh.name}: num_frames must be >= 1; got {mesh.num_frames}")


def finish_mesh(source: str | Path, fmt: str, vertices: np.ndarray, faces: np.ndarray, *, name: str | None = None,
                category: str = "", topology: str = "", num_frames: int = 1,
                frame_fn: Callable[[float], np.ndarray] | None = None, meta: dict | None = None,
                **attributes) -> AnimatedMesh:  # fmt: skip
    """The last step of every loader: one way to turn decoded arrays into a checked AnimatedMesh.

    Args:
        source: the file read (or a word such as "procedural"); recorded as ``meta["source"]``.
        fmt: the format name, recorded as ``meta["format"]`` (e.g. "threejs-json-v2").
        vertices: (V, 3) rest shape; faces: (F, 3) int triangles in any winding.
        name: asset name (default: the stem of ``source``); topology: default ``name``.
        num_frames, frame_fn: the animation (default: one frame, the rest shape).
        meta: loader-specific extras, kept.
        **attributes: other :class:`AnimatedMesh` fields (vertex_colors, face_colors, uvs, texture, fps).

    Returns:
        The mesh with faces reversed when the rest shape's signed volume is negative (so faces are
        counter-clockwise seen from outside; ``meta["winding_flipped"]`` says whether they were),
        validated by :func:`check_mesh` (ValueError naming the field otherwise).
    """
    verts = np.asarray(vertices, dtype=np.float32)
    name = name or Path(str(source)).stem
    if frame_fn is None:
        rest = verts.copy()

        def frame_fn(t: float) -> np.ndarray:
            return rest

    info = {"source": str(source), "format": fmt, **(meta or {})}
    mesh = AnimatedMesh(name=name, category=category, vertices=verts, faces=np.asarray(faces, dtype=np.int64),
                        num_frames=int(num_frames), frame_fn=frame_fn, topology=topology or name, meta=info,
                        **attributes)  # fmt: skip
    check_mesh(mesh)  # before orienting: the signed volume needs valid indices
    mesh.faces, mesh.meta["winding_flipped"] = orient_outward(verts, mesh.faces)
    return mesh
