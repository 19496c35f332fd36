"""The UV map Phi of the template, its texel table, texture sampling and UV export.

Phi sends a point X != 0 (a template vertex's direction from the origin) to grid units of a UV
image (``grid_sample``'s: x right, y down, [-1, 1] edge to edge)::

    theta = arccos(y / |X|)  in [0, pi], from the +y pole
    phi   = atan2(x, z)      in [-pi, pi], 0 toward +z (the head), +pi/2 toward +x
    u = phi / pi,  v = 2 theta / pi - 1

so the UV image's top row is the +y pole, its centre column the front (+z), and its left and
right edges the seam at the back (phi = +-pi, x = 0, z < 0). The mirror x -> -x is u -> -u.
These are grid units: never hand them to ``renderers.textures.sample_uv_image``, which expects
[0, 1] with v up; this module's :func:`sample_uv_image` takes them.

The texel table holds Phi of each surface texel's centre (``renderers.textures.texel_barycentrics``:
the renderer's texel layout) on the template projected onto the unit sphere. A texture flow
(B, 2, Huv, Wuv), channels (x right, y down) in grid units of the network's input crop, sampled at
the table gives where in the crop each texel looks; the crop sampled there gives the (B, F, R^2, 3)
surface texture for ``renderers.rasterize(..., texture_type="surface")``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from renderers.textures import texel_barycentrics

# A unit direction within this distance of the y axis is a pole (u undefined there), within this
# distance of the half-plane x = 0, z < 0 on the seam: far below the angular size of any template
# face (an icosphere level 7 edge is ~5e-3 rad), far above float32 rounding of a snapped x = 0.
_AXIS_EPS = 1e-6
# grid_sample settings of every sampling in the model (see the package docstring).
_GRID = dict(mode="bilinear", padding_mode="border", align_corners=False)


def _check_tensor(x, name: str, last: int) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    if x.dim() < 1 or x.shape[-1] != last:
        raise ValueError(f"{name}: expected shape (..., {last}), got {tuple(x.shape)}")
    return x


def sphere_to_uv(points: torch.Tensor) -> torch.Tensor:
    """Phi: points (..., 3), any nonzero length -> (..., 2) (u, v) in grid units.

    Concretely, ``out[..., 0] = atan2(x, z) / pi`` in [-1, 1] and ``out[..., 1] = 2 theta / pi - 1``
    with theta = arccos(y / |X|) (computed as atan2(sqrt(x^2 + z^2), y), the same angle without
    arccos's rounding near the poles). At the poles u is atan2(0, 0) / pi = 0.
    """
    _check_tensor(points, "points", 3)
    x, y, z = points.unbind(-1)
    theta = torch.atan2(torch.sqrt(x * x + z * z), y)
    return torch.stack((torch.atan2(x, z) / math.pi, 2 * theta / math.pi - 1), dim=-1)


def uv_to_sphere(uv: torch.Tensor) -> torch.Tensor:
    """Phi^-1: (..., 2) grid units -> (..., 3) unit vectors; ``uv_to_sphere(sphere_to_uv(X)) = X / |X|``.

    Concretely, with theta = (v + 1) pi / 2, phi = u pi: out = (sin theta sin phi, cos theta,
    sin theta cos phi). u is periodic (u and u + 2 give the same point).
    """
    _check_tensor(uv, "uv", 2)
    theta, phi = (uv[..., 1] + 1) * (math.pi / 2), uv[..., 0] * math.pi
    s = torch.sin(theta)
    return torch.stack((s * torch.sin(phi), torch.cos(theta), s * torch.cos(phi)), dim=-1)


def mirror_uv(uv: torch.Tensor) -> torch.Tensor:
    """(..., 2) -> (..., 2): the UV of the mirrored point (-x, y, z), i.e. (-u, v)."""
    _check_tensor(uv, "uv", 2)
    return uv * torch.tensor([-1.0, 1.0], dtype=uv.dtype, device=uv.device)


def uv_pixel_centres(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """(Huv, Wuv, 2) grid coordinates of the pixel centres of a UV image (align_corners=False).

    Concretely, ``out[r, c] = ((2 c + 1) / Wuv - 1, (2 r + 1) / Huv - 1)``.
    """
    if height < 1 or width < 1:
        raise ValueError(f"UV image size must be >= 1 x 1, got {height} x {width}")
    y = (2 * torch.arange(height, dtype=dtype, device=device) + 1) / height - 1
    x = (2 * torch.arange(width, dtype=dtype, device=device) + 1) / width - 1
    return torch.stack(torch.meshgrid(x, y, indexing="xy"), dim=-1)


def _sphere_vertices(vertices: torch.Tensor) -> torch.Tensor:
    length = vertices.norm(dim=-1, keepdim=True)
    if bool((length <= 0).any()):
        raise ValueError("template vertices: a vertex lies at the origin, where Phi is undefined")
    return vertices / length


def texel_uv_table(template, r: int) -> torch.Tensor:
    """The constant texel table of a template: (F, R*R, 2) float32 (u, v) grid units.

    Args:
        template: anything with ``vertices`` (V, 3) and ``faces`` (F, 3) (a
            :class:`vmr.model.template.Template`).
        r: texels per face side R (``RasterSettings`` surface textures have R*R texels a face).

    Concretely, ``out[f, k] = Phi(p / |p|)`` with ``p = sum_c w[k, c] X[faces[f, c]]``, X the
    template vertices projected onto the unit sphere and ``w = texel_barycentrics(R)`` the
    centre of the renderer's texel k. No gradient (the table is a constant of the template).
    """
    verts = torch.as_tensor(template.vertices).detach().to(torch.float64)
    faces = torch.as_tensor(template.faces).long()
    if verts.dim() != 2 or verts.shape[1] != 3:
        raise ValueError(f"template.vertices: expected shape (V, 3), got {tuple(verts.shape)}")
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise ValueError(f"template.faces: expected shape (F, 3), got {tuple(faces.shape)}")
    corners = _sphere_vertices(verts)[faces]  # (F, 3 corners, 3)
    points = torch.einsum("tc,fcx->ftx", texel_barycentrics(r, torch.float64), corners)
    return sphere_to_uv(points).to(torch.float32)


def sample_uv_image(uv_image: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of a UV-space map at grid-unit points (the texel table, or any (u, v)).

    Args:
        uv_image: (B, C, Huv, Wuv) float, e.g. a texture (C = 3) or a texture flow (C = 2).
        table: (F, T, 2) shared by the batch, or (B, F, T, 2); (u, v) grid units (u = grid x,
            v = grid y, down).

    Returns:
        (B, F, T, C), ``out[b, f, t] = grid_sample(uv_image, table)[b, :, f, t]`` with
        align_corners=False and border padding. Differentiable w.r.t. both inputs.
    """
    if not isinstance(uv_image, torch.Tensor) or not isinstance(table, torch.Tensor):
        raise TypeError("uv_image and table: expected torch.Tensors")
    if uv_image.dim() != 4 or not uv_image.is_floating_point():
        raise ValueError(f"uv_image: expected a float tensor of shape (B, C, Huv, Wuv), got {tuple(uv_image.shape)}")
    b = uv_image.shape[0]
    if table.dim() == 3:
        table = table.unsqueeze(0).expand(b, *table.shape)
    if table.dim() != 4 or table.shape[0] != b or table.shape[-1] != 2:
        raise ValueError(f"table: expected shape (F, T, 2) or ({b}, F, T, 2), got {tuple(table.shape)}")
    if table.device != uv_image.device:
        raise ValueError(f"table: on {table.device}, uv_image on {uv_image.device}")
    out = F.grid_sample(uv_image, table.to(uv_image.dtype), **_GRID)  # (B, C, F, T)
    return out.permute(0, 2, 3, 1)


def flow_to_texture(flow: torch.Tensor, image: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """Surface texture from a texture flow: (B, 2, Huv, Wuv), (B, 3, H, W), table -> (B, F, T, 3).

    ``flow`` holds, per UV pixel, the point of ``image`` (the network's input crop) that colours
    that UV point, as (x right, y down) grid units of the crop. Concretely,
    ``out[b, f, t] = image[b] sampled at g``, ``g = flow[b] sampled at table[f, t]`` (both
    bilinear, align_corners=False, border padding). Differentiable w.r.t. flow and image;
    ``sample_uv_image(flow, table)`` alone gives g (B, F, T, 2), as the distance-transform loss needs.
    """
    if not isinstance(flow, torch.Tensor) or flow.dim() != 4 or flow.shape[1] != 2:
        raise ValueError(f"flow: expected a tensor of shape (B, 2, Huv, Wuv), got {getattr(flow, 'shape', flow)}")
    if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[0] != flow.shape[0]:
        raise ValueError(
            f"image: expected a tensor of shape ({flow.shape[0]}, C, H, W), got {getattr(image, 'shape', image)}"
        )
    where = sample_uv_image(flow, table)  # (B, F, T, 2)
    return sample_uv_image(image, where)


class ExportedUVs(NamedTuple):
    """UVs for file export, vertices split on the seam and at the poles.

    vt: (T, 2) float32 OBJ texture coordinates ((u + 1) / 2, (1 - v) / 2): origin at the bottom
        left of the texture image, the image's top row being the +y pole. u may pass 1 or 0 by
        less than a face on faces that straddle the seam: the texture repeats in u (the glTF
        default sampler wraps, as do OBJ viewers), and u and u + 2 are the same meridian.
    face_vt: (F, 3) int64, the vt of each face corner.
    vertex: (T,) int64, the template vertex of each vt (a split vertex appears once per vt).
    """

    vt: torch.Tensor
    face_vt: torch.Tensor
    vertex: torch.Tensor


def export_uvs(template_vertices, faces) -> ExportedUVs:
    """Per-corner UVs of a template for OBJ / glTF export (see :class:`ExportedUVs`).

    Args:
        template_vertices: (V, 3) the template (its directions from the origin are mapped by Phi).
        faces: (F, 3) int.

    A face whose corners span more than half the u range (it crosses the seam at the back) takes
    its corners to the side of the seam where most of it lies (the sign of the sum of its corners'
    x; a seam vertex, x = 0 and z < 0, takes u = +1 or -1 accordingly); a pole corner takes the
    mean u of its face's other corners. Corners of one vertex with the same (u, v) share a vt.
    """
    v = torch.as_tensor(template_vertices).detach().to(torch.float64).cpu()
    f = torch.as_tensor(faces).long().cpu()
    if v.dim() != 2 or v.shape[1] != 3:
        raise ValueError(f"template_vertices: expected shape (V, 3), got {tuple(v.shape)}")
    if f.dim() != 2 or f.shape[1] != 3:
        raise ValueError(f"faces: expected shape (F, 3), got {tuple(f.shape)}")
    d = _sphere_vertices(v)
    uv = sphere_to_uv(d)
    seam = (d[:, 0].abs() <= _AXIS_EPS) & (d[:, 2] < 0)
    uv[:, 0] = torch.where(seam, torch.ones_like(uv[:, 0]), uv[:, 0])  # +-1: resolved per face below
    pole = torch.sqrt(d[:, 0] ** 2 + d[:, 2] ** 2) <= _AXIS_EPS

    u = uv[f, 0]  # (F, 3) per corner
    at_pole = pole[f]
    big, small = torch.full_like(u, -math.inf), torch.full_like(u, math.inf)
    span = torch.where(at_pole, big, u).amax(1) - torch.where(at_pole, small, u).amin(1)
    crosses = span > 1
    positive_side = d[f, 0].sum(1) >= 0
    u = torch.where(crosses[:, None] & positive_side[:, None] & (u < 0), u + 2, u)
    u = torch.where(crosses[:, None] & ~positive_side[:, None] & (u > 0), u - 2, u)
    others = (~at_pole).to(u.dtype)
    mean_u = (u * others).sum(1) / others.sum(1).clamp(min=1)
    u = torch.where(at_pole, mean_u[:, None], u)

    # one vt per distinct (vertex, u) (v is the vertex's own)
    keys = np.stack((f.reshape(-1).numpy().astype(np.float64), u.reshape(-1).numpy()), axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    vertex = torch.as_tensor(unique[:, 0], dtype=torch.int64)
    grid_uv = torch.stack((torch.as_tensor(unique[:, 1]), uv[vertex, 1]), dim=-1)
    vt = torch.stack(((grid_uv[:, 0] + 1) / 2, (1 - grid_uv[:, 1]) / 2), dim=-1).to(torch.float32)
    face_vt = torch.as_tensor(inverse.reshape(-1), dtype=torch.int64).reshape(f.shape)
    return ExportedUVs(vt, face_vt, vertex)


def vt_to_uv(vt: torch.Tensor) -> torch.Tensor:
    """OBJ texture coordinates (..., 2) -> grid units (..., 2): (2 vt_x - 1, 1 - 2 vt_y)."""
    _check_tensor(vt, "vt", 2)
    return torch.stack((2 * vt[..., 0] - 1, 1 - 2 * vt[..., 1]), dim=-1)


def gltf_texcoords(vt: torch.Tensor) -> torch.Tensor:
    """OBJ vt (..., 2) -> glTF TEXCOORD_0 (..., 2), origin at the image's top left: (vt_x, 1 - vt_y).

    (trimesh keeps ``visual.uv`` in the OBJ convention and applies this flip itself when it
    writes glTF / GLB: hand it ``vt``, not these.)
    """
    _check_tensor(vt, "vt", 2)
    return torch.stack((vt[..., 0], 1 - vt[..., 1]), dim=-1)
