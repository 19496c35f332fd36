"""Culling shared by every backend (no gradients): which pixel centres each face can touch.

The spec's step 1 skips face f at pixel p when p lies outside f's 2-D bounding box grown by
sqrt(T). Here that box is turned into pixel ranges, into explicit pixel-face pairs (the torch
backend) and into per-tile face lists (the kernel backends). Everything is conservative by one
pixel; the exact test :func:`in_grown_box` is then applied per pair, in the input's dtype:

    keep  <=>  xmin - sqrt(T) <= px <= xmax + sqrt(T)  and  ymin - sqrt(T) <= py <= ymax + sqrt(T)

Faces with any corner depth z <= 0 are dropped here for good (the spec skips them everywhere).
Pixel centre of (row r, column c): px = (2c + 1 - W) / s, py = (H - 1 - 2r) / s, s = min(H, W).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .settings import RasterSettings


def pixel_x(c: torch.Tensor, settings: RasterSettings, dtype: torch.dtype) -> torch.Tensor:
    """NDC x of the centre of column c (any shape, integer) in ``dtype``."""
    return (2 * c + 1 - settings.width).to(dtype) / settings.scale


def pixel_y(r: torch.Tensor, settings: RasterSettings, dtype: torch.dtype) -> torch.Tensor:
    """NDC y of the centre of row r (any shape, integer) in ``dtype``."""
    return (settings.height - 1 - 2 * r).to(dtype) / settings.scale


def face_boxes(face_vertices: torch.Tensor, settings: RasterSettings):
    """Grown boxes and validity. face_vertices (B, F, 3, 3) ->
    (xlo, xhi, ylo, yhi) each (B, F) in NDC (grown by sqrt(T)), valid (B, F) bool (all z > 0)."""
    fv = face_vertices.detach()
    grow = settings.sqrt_threshold
    x, y, z = fv[..., 0], fv[..., 1], fv[..., 2]
    valid = (z > 0).all(dim=-1)
    return x.amin(-1) - grow, x.amax(-1) + grow, y.amin(-1) - grow, y.amax(-1) + grow, valid


def face_pixel_ranges(face_vertices: torch.Tensor, settings: RasterSettings):
    """Conservative inclusive pixel ranges of every face's grown box.

    Returns c0, c1, r0, r1, each (B, F) int64, clamped to the image; a face touching no pixel
    (or invalid) has c1 < c0.
    """
    xlo, xhi, ylo, yhi, valid = face_boxes(face_vertices, settings)
    s, h, w = settings.scale, settings.height, settings.width
    # column c has centre x = (2c + 1 - W)/s  <=>  c = (x s + W - 1)/2 ; row r: r = (H - 1 - y s)/2
    c0 = torch.floor((xlo.double() * s + w - 1) / 2).clamp(-1, w) .long()
    c1 = torch.ceil((xhi.double() * s + w - 1) / 2).clamp(-1, w).long()
    r0 = torch.floor((h - 1 - yhi.double() * s) / 2).clamp(-1, h).long()
    r1 = torch.ceil((h - 1 - ylo.double() * s) / 2).clamp(-1, h).long()
    c0, r0 = c0.clamp(min=0), r0.clamp(min=0)
    c1, r1 = c1.clamp(max=w - 1), r1.clamp(max=h - 1)
    empty = ~valid | (c1 < c0) | (r1 < r0)
    c1 = torch.where(empty, c0 - 1, c1)
    r1 = torch.where(empty, r0 - 1, r1)
    return c0, c1, r0, r1


def in_grown_box(fv_pairs: torch.Tensor, px: torch.Tensor, py: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
    """The exact step-1 test. fv_pairs (P, 3, 3), px, py (P,) -> (P,) bool."""
    grow = settings.sqrt_threshold
    x, y = fv_pairs[..., 0], fv_pairs[..., 1]
    return (
        (px >= x.amin(-1) - grow) & (px <= x.amax(-1) + grow) & (py >= y.amin(-1) - grow) & (py <= y.amax(-1) + grow)
    )


@dataclass(frozen=True)
class Pairs:
    """Pixel-face pairs that survive the exact box test, in (b, f, r, c) order of enumeration.

    Attributes (all (P,) int64): ``bf`` = b * F + f, ``face`` = f, ``pixel`` = (b * H + r) * W + c,
    ``row`` r and ``col`` c.
    """

    bf: torch.Tensor
    face: torch.Tensor
    pixel: torch.Tensor
    row: torch.Tensor
    col: torch.Tensor


def pair_counts(face_vertices: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
    """(B * F,) int64: conservative number of pixels in each face's grown box."""
    c0, c1, r0, r1 = face_pixel_ranges(face_vertices, settings)
    return ((c1 - c0 + 1).clamp(min=0) * (r1 - r0 + 1).clamp(min=0)).reshape(-1)


def chunk_faces(counts: torch.Tensor, max_pairs: int) -> list[tuple[int, int]]:
    """Split flat face ids [0, B*F) into consecutive ranges of at most ``max_pairs`` candidate pairs.

    A single face with more candidates than ``max_pairs`` gets a range of its own.
    """
    total = int(counts.sum())
    n = counts.numel()
    if total <= max_pairs:
        return [(0, n)]
    csum = torch.cumsum(counts, 0)
    bounds = [0]
    while bounds[-1] < n:
        start = bounds[-1]
        base = int(csum[start - 1]) if start > 0 else 0
        end = int(torch.searchsorted(csum, base + max_pairs, right=True))
        bounds.append(max(end, start + 1))
    bounds[-1] = n
    return list(zip(bounds[:-1], bounds[1:]))


def enumerate_pairs(
    face_vertices: torch.Tensor, settings: RasterSettings, face_range: tuple[int, int] | None = None
) -> Pairs:
    """Every (pixel, face) pair passing the exact box test, for flat face ids in ``face_range``.

    face_vertices (B, F, 3, 3) -> :class:`Pairs`, pairs of one face contiguous and row-major.
    """
    fv = face_vertices.detach()
    b, f = fv.shape[:2]
    h, w = settings.height, settings.width
    c0, c1, r0, r1 = (t.reshape(-1) for t in face_pixel_ranges(fv, settings))
    lo, hi = face_range if face_range is not None else (0, b * f)
    ids = torch.arange(lo, hi, device=fv.device)
    c0, c1, r0, r1 = c0[lo:hi], c1[lo:hi], r0[lo:hi], r1[lo:hi]
    ncol = (c1 - c0 + 1).clamp(min=0)
    n = ncol * (r1 - r0 + 1).clamp(min=0)
    total = int(n.sum())
    owner = torch.repeat_interleave(torch.arange(ids.numel(), device=fv.device), n, output_size=total)
    start = torch.cumsum(n, 0) - n
    local = torch.arange(total, device=fv.device) - start[owner]
    nc = ncol[owner]
    row = r0[owner] + torch.div(local, nc, rounding_mode="floor")
    col = c0[owner] + local % nc
    bf = ids[owner]
    fvp = fv.reshape(b * f, 3, 3)[bf]
    keep = in_grown_box(fvp, pixel_x(col, settings, fv.dtype), pixel_y(row, settings, fv.dtype), settings)
    bf, row, col = bf[keep], row[keep], col[keep]
    batch = torch.div(bf, f, rounding_mode="floor")
    return Pairs(bf=bf, face=bf - batch * f, pixel=(batch * h + row) * w + col, row=row, col=col)


# Tile size in pixels: 8x8 keeps a tile's face list short at the training sizes (64-256 px)
# while the per-tile overhead stays below the per-pair work.
TILE_SIZE = 8


@dataclass(frozen=True)
class TileBins:
    """Faces per screen tile, as a CSR list with no fixed capacity (nothing can overflow).

    Attributes:
        offsets: (B * TY * TX + 1,) int32; faces of tile t of batch b (t = ty * TX + tx) are
            ``faces[offsets[b*TY*TX + t] : offsets[b*TY*TX + t + 1]]``.
        faces: (N,) int32 face indices in [0, F), ascending within each tile.
        tile_size: pixels per tile side; tiles_x = TX, tiles_y = TY.
    """

    offsets: torch.Tensor
    faces: torch.Tensor
    tile_size: int
    tiles_x: int
    tiles_y: int

    @property
    def max_per_tile(self) -> int:
        return int((self.offsets[1:] - self.offsets[:-1]).max()) if self.offsets.numel() > 1 else 0


def tile_bins(face_vertices: torch.Tensor, settings: RasterSettings, tile_size: int = TILE_SIZE) -> TileBins:
    """Assign every valid face to the tiles its conservative grown box overlaps.

    face_vertices (B, F, 3, 3) -> :class:`TileBins` on the same device.
    """
    b, f = face_vertices.shape[:2]
    dev = face_vertices.device
    tx, ty = math.ceil(settings.width / tile_size), math.ceil(settings.height / tile_size)
    c0, c1, r0, r1 = (t.reshape(-1) for t in face_pixel_ranges(face_vertices, settings))
    nonempty = c1 >= c0
    t_c0, t_c1 = torch.div(c0, tile_size, rounding_mode="floor"), torch.div(c1, tile_size, rounding_mode="floor")
    t_r0, t_r1 = torch.div(r0, tile_size, rounding_mode="floor"), torch.div(r1, tile_size, rounding_mode="floor")
    ntx = torch.where(nonempty, t_c1 - t_c0 + 1, torch.zeros_like(t_c0))
    nty = torch.where(nonempty, t_r1 - t_r0 + 1, torch.zeros_like(t_r0))
    n = ntx * nty
    total = int(n.sum())
    owner = torch.repeat_interleave(torch.arange(b * f, device=dev), n, output_size=total)
    start = torch.cumsum(n, 0) - n
    local = torch.arange(total, device=dev) - start[owner]
    nx = ntx[owner]
    tile_row = t_r0[owner] + torch.div(local, nx, rounding_mode="floor")
    tile_col = t_c0[owner] + local % nx
    batch = torch.div(owner, f, rounding_mode="floor")
    key = (batch * ty + tile_row) * tx + tile_col
    key, order = torch.sort(key, stable=True)
    faces = (owner[order] - batch[order] * f).to(torch.int32)
    counts = torch.bincount(key, minlength=b * ty * tx)
    offsets = torch.zeros(b * ty * tx + 1, dtype=torch.int64, device=dev)
    offsets[1:] = torch.cumsum(counts, 0)
    if offsets[-1] >= 2**31:
        raise ValueError(f"{int(offsets[-1])} tile-face entries exceed int32; render fewer or smaller images")
    return TileBins(offsets.to(torch.int32), faces, tile_size, tx, ty)
