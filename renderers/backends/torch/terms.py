"""The spec's per pixel-face formulas (steps 2-8) as broadcastable torch expressions.

Everything here is elementwise over matching leading dimensions ``(...)``: the pair-list
backend calls it with (P,) pairs, the dense baseline with (B, H*W, F). It is the readable
statement of the function every backend computes; kernels in other backends follow it term by
term:

- ``area = (x1-x0)(y2-y0) - (x2-x0)(y1-y0)``: twice the signed area; front-facing iff > 0.
  For the barycentrics it is floored to |area| >= AREA_EPS with its sign kept (0 counts as +);
  the epsilons and the tie rule of the minima are ``renderers.constants``'.
- ``w0 = cross(v1-p, v2-p)/area``, ``w1 = cross(v2-p, v0-p)/area``, ``w2 = cross(v0-p, v1-p)/area``.
- d2: min over edges (v0v1, v1v2, v2v0) of the squared distance to the segment,
  ``t = clamp(dot(p-a, b-a)/|b-a|^2, 0, 1)`` (t = 0 for a zero-length edge); on a tie the
  lowest-index edge takes the gradient (:func:`first_min`), as the barycentric min's lowest-index w.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ...checks import texels_per_side
from ...constants import AREA_EPS, SOFTPLUS_LINEAR, WSUM_EPS, ZINV_EPS
from ...settings import RasterSettings


@dataclass
class PairTerms:
    """Per pixel-face quantities, each of shape (...)."""

    a: torch.Tensor  # sigmoid argument of the coverage (only meaningful where keep)
    keep: torch.Tensor  # bool: not skipped (steps 1 and 3)
    inside01: torch.Tensor  # bool: all w in [0, 1] (hard coverage, hard RGB)
    # the RGB terms (steps 5, 6); None with settings.alpha_only, where nothing reads them
    zp: torch.Tensor | None  # interpolated depth (step 5)
    wn: torch.Tensor | None  # (..., 3) clipped, normalized barycentrics w'
    rgb_ok: torch.Tensor | None  # bool: keep, near <= zp <= far and facing passed (reaches RGB)


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def first_min(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """min(a, b) elementwise whose gradient goes to ``a`` on a tie (``renderers.constants``' tie
    rule; torch.minimum would split it in halves). Concretely, out = a where a <= b, else b."""
    return torch.where(a <= b, a, b)


def _segment_d2(ax, ay, bx, by, px, py):
    ex, ey = bx - ax, by - ay
    l2 = ex * ex + ey * ey
    nonzero = l2 > 0
    t = ((px - ax) * ex + (py - ay) * ey) / torch.where(nonzero, l2, torch.ones_like(l2))
    t = torch.where(nonzero, t, torch.zeros_like(t)).clamp(0.0, 1.0)
    dx, dy = px - (ax + t * ex), py - (ay + t * ey)
    return dx * dx + dy * dy


def pair_terms(v: torch.Tensor, px: torch.Tensor, py: torch.Tensor, settings: RasterSettings) -> PairTerms:
    """v (..., 3, 3) face corners (x, y, z); px, py (...) pixel centres -> :class:`PairTerms`.

    The grown-box test of step 1 is not applied here (the caller culls by it). With
    ``settings.alpha_only`` the depth, w' and the RGB tests (steps 5, 6) are not computed.
    """
    x0, y0, z0 = v[..., 0, 0], v[..., 0, 1], v[..., 0, 2]
    x1, y1, z1 = v[..., 1, 0], v[..., 1, 1], v[..., 1, 2]
    x2, y2, z2 = v[..., 2, 0], v[..., 2, 1], v[..., 2, 2]
    area = _cross(x1 - x0, y1 - y0, x2 - x0, y2 - y0)
    area_c = torch.where(area >= 0, area.clamp(min=AREA_EPS), area.clamp(max=-AREA_EPS))
    w0 = _cross(x1 - px, y1 - py, x2 - px, y2 - py) / area_c
    w1 = _cross(x2 - px, y2 - py, x0 - px, y0 - py) / area_c
    w2 = _cross(x0 - px, y0 - py, x1 - px, y1 - py) / area_c
    w = torch.stack((w0, w1, w2), dim=-1)
    inside01 = ((w >= 0) & (w <= 1)).all(dim=-1)
    thr = settings.threshold
    if settings.dist_mode == "euclidean":
        d2 = first_min(
            first_min(_segment_d2(x0, y0, x1, y1, px, py), _segment_d2(x1, y1, x2, y2, px, py)),
            _segment_d2(x2, y2, x0, y0, px, py),
        )
        inside = (w > 0).all(dim=-1)
        keep = inside | (d2 < thr)
        a = torch.where(inside, d2, -d2) / settings.sigma
    elif settings.dist_mode == "barycentric":
        m = first_min(first_min(w0, w1), w2)
        d = torch.sign(m) * m * m
        keep = -d < thr
        a = d / settings.sigma
    else:  # hard
        keep = inside01
        a = torch.full_like(w0, float("inf"))
    if settings.alpha_only:
        return PairTerms(a=a, keep=keep, inside01=inside01, zp=None, wn=None, rgb_ok=None)
    wc = w.clamp(0.0, 1.0)
    wn = wc / wc.sum(dim=-1, keepdim=True).clamp(min=WSUM_EPS)
    z = torch.stack((z0, z1, z2), dim=-1)
    zp = 1.0 / (wn / z).sum(dim=-1).clamp(min=ZINV_EPS)
    rgb_ok = keep & (zp >= settings.near) & (zp <= settings.far)
    if not settings.double_sided:
        rgb_ok = rgb_ok & (area > 0)
    return PairTerms(a=a, keep=keep, inside01=inside01, zp=zp, wn=wn, rgb_ok=rgb_ok)


def coverage(terms: PairTerms, settings: RasterSettings) -> torch.Tensor:
    """D = sigmoid(a) (1 for hard coverage), zero where skipped. Shape (...)."""
    if settings.dist_mode == "hard":
        return terms.keep.to(terms.a.dtype)
    return torch.where(terms.keep, torch.sigmoid(terms.a), torch.zeros_like(terms.a))


def neg_log_transmittance(terms: PairTerms) -> torch.Tensor:
    """softplus(a) where kept, 0 elsewhere: the stable summand of L = log(1 - A) = -sum softplus(a)."""
    a = torch.where(terms.keep, terms.a, torch.full_like(terms.a, -30.0))
    return torch.where(terms.keep, F.softplus(a, threshold=SOFTPLUS_LINEAR), torch.zeros_like(a))


def normalized_depth(terms: PairTerms, settings: RasterSettings) -> torch.Tensor:
    """z~ = (far - zp) / (far - near), shape (...)."""
    return (settings.far - terms.zp) / (settings.far - settings.near)


def vertex_colour(wn: torch.Tensor, corner_colours: torch.Tensor) -> torch.Tensor:
    """Vertex texture at p (step 7): wn (..., 3), corner_colours (..., 3, 3) [corner, rgb] -> (..., 3)."""
    return (wn.unsqueeze(-1) * corner_colours).sum(dim=-2)


def texel_index(wn: torch.Tensor, r: int) -> torch.Tensor:
    """Surface texel chosen by w' (..., 3) for R = r texels a side (step 7) -> (...) int64 in [0, R*R).

    i = floor(w'_0 R), j = floor(w'_1 R), clamped to [0, R-1]; the lower half (texel j R + i) when
    R - 1 - i - j <= w'_2 R, else the upper half (R-1-j) R + (R-1-i).
    """
    wd = wn.detach()
    i = torch.floor(wd[..., 0] * r).clamp(0, r - 1)
    j = torch.floor(wd[..., 1] * r).clamp(0, r - 1)
    lower = (r - 1 - i - j) <= wd[..., 2] * r
    idx = torch.where(lower, j * r + i, (r - 1 - j) * r + (r - 1 - i))
    return idx.long()


def gather_rows(src: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Rows of ``src`` (N, ...) at ``index`` (...) int64 -> (..., *src.shape[1:]).

    Concretely, out[i] = src[index[i]]. The backward sums repeated rows with ``index_add_``, which
    adds in index order on the CPU; plain advanced indexing backpropagates through
    ``index_put_(accumulate=True)``, whose float32 CPU kernel adds with atomics across threads
    (an order that varies run to run).
    """
    rows = src.index_select(0, index.reshape(-1))
    return rows.reshape(*index.shape, *src.shape[1:])


def gather_colour(terms: PairTerms, textures_flat: torch.Tensor, face_flat: torch.Tensor,
                  settings: RasterSettings, texels: int) -> torch.Tensor:  # fmt: skip
    """Colour c_f at p for faces ``face_flat`` (...) int64 (flat ids b * F + f) -> (..., 3).

    textures_flat: (B * F * T, 3), T = R*R texels ("surface") or 3 corners ("vertex").
    """
    if settings.texture_type == "vertex":
        corners = face_flat.unsqueeze(-1) * 3 + torch.arange(3, device=face_flat.device)
        return vertex_colour(terms.wn, gather_rows(textures_flat, corners))
    r = texels_per_side(texels)
    return gather_rows(textures_flat, face_flat * texels + texel_index(terms.wn, r))
