"""Gathering per-face data from per-vertex data."""

from __future__ import annotations

import torch

from . import checks


def check_faces(faces: torch.Tensor, num_vertices: int) -> None:
    """faces (F, 3) integer with every index in [0, V)."""
    checks.check_tensor(faces, "faces")
    checks.check_shape(faces, "faces", ("F", 3))
    checks.check_index(faces, "faces", num_vertices, "V")


def face_vertices(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """verts (B, V, C) and faces (F, 3) int -> (B, F, 3, C); concretely out[b, f, k] = verts[b, faces[f, k]].

    Used for projected positions (C = 3) and for vertex colours (C = 3), giving the
    (B, F, 3, 3) "vertex" textures of the rasterizer.
    """
    checks.check_tensor(verts, "verts")
    if verts.dim() != 3:
        raise ValueError(f"verts: expected shape (B, V, C), got {tuple(verts.shape)}")
    check_faces(faces, verts.shape[1])
    if faces.device != verts.device:
        raise ValueError(f"faces on {faces.device} but verts on {verts.device}; move them to one device")
    # index_select backpropagates with index_add_, which sums a vertex's faces in index order on the
    # CPU; advanced indexing (verts[:, faces]) would sum them with float32 atomics across threads.
    b, v, c = verts.shape
    flat = faces.long().reshape(-1)
    return verts.index_select(1, flat).reshape(b, *faces.shape, c)


vertex_colors_to_face_textures = face_vertices
