"""Optional Lambert shading (ambient + one directional light) of vertex or texel colours."""

from __future__ import annotations

import torch

from .textures import texel_barycentrics


def face_normals(face_vertices_world: torch.Tensor) -> torch.Tensor:
    """(B, F, 3, 3) world-space corners -> (B, F, 3) unit outward normals of CCW faces."""
    v0, v1, v2 = face_vertices_world.unbind(-2)
    n = torch.cross(v1 - v0, v2 - v0, dim=-1)
    return n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """verts (B, V, 3), faces (F, 3) -> (B, V, 3) area-weighted unit vertex normals."""
    fv = verts[:, faces.long()]
    n = torch.cross(fv[:, :, 1] - fv[:, :, 0], fv[:, :, 2] - fv[:, :, 0], dim=-1)
    out = torch.zeros_like(verts)
    for k in range(3):
        out = out.index_add(1, faces[:, k].long(), n)
    return out / out.norm(dim=-1, keepdim=True).clamp(min=1e-12)


def lambert(colors: torch.Tensor, normals: torch.Tensor, light_dir, ambient: float = 0.5,
            diffuse: float = 0.5) -> torch.Tensor:  # fmt: skip
    """colors (..., 3) * (ambient + diffuse * max(0, n . l)); normals (..., 3) broadcast with colors;
    light_dir (3,) points from the surface toward the light (normalized here)."""
    l = torch.as_tensor(light_dir, dtype=colors.dtype, device=colors.device)
    l = l / l.norm().clamp(min=1e-12)
    return colors * (ambient + diffuse * (normals * l).sum(-1, keepdim=True).clamp(min=0))


def shade_vertex_textures(textures: torch.Tensor, verts: torch.Tensor, faces: torch.Tensor, light_dir,
                          ambient: float = 0.5, diffuse: float = 0.5) -> torch.Tensor:  # fmt: skip
    """(B, F, 3, 3) vertex textures lit with smooth vertex normals of verts (B, V, 3) (world space)."""
    n = vertex_normals(verts, faces)[:, faces.long()]
    return lambert(textures, n, light_dir, ambient, diffuse)


def shade_surface_textures(textures: torch.Tensor, verts: torch.Tensor, faces: torch.Tensor, light_dir,
                           ambient: float = 0.5, diffuse: float = 0.5) -> torch.Tensor:  # fmt: skip
    """(B, F, R*R, 3) surface textures lit with the smooth normal interpolated at each texel centre."""
    r = int(round(textures.shape[2] ** 0.5))
    w = texel_barycentrics(r, textures.dtype, textures.device)
    n = torch.einsum("tk,bfkc->bftc", w, vertex_normals(verts, faces)[:, faces.long()])
    n = n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return lambert(textures, n, light_dir, ambient, diffuse)
