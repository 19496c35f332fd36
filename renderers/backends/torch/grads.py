"""The hand-written backward of the torch backend: the chain rule of the spec's function over the
pair sets of ``pairs.py``, in vectorised torch ops (no autograd graph).

Per-pixel factors first (:func:`pixel_factors`, from the output gradient and the forward's sums),
N = B * H * W:

    prod alpha:  A = -expm1(-L), L = sum softplus(a)   ->  kL = gA exp(-L),  g_a = kL softplus'(a)
    sum alpha:   A = sum D / F                          ->  kD = gA / F,      g_a = kD D (1 - D)
    softmax RGB: I = (sum_f w_f c_f + w_bg c_bg) / S    ->  u = gI / S,  wv = <gI, I> / S,
                 g_w_f = <u, c_f> - wv,  g_c_f = u w_f     (S the denominator, background included)
    hard RGB:    I = c_winner                           ->  g_c_winner = gI

then, per pair (:func:`chunk_backward`), with w_f = D expo and expo = exp((z~ - m)/gamma):

    g_D = g_w expo -> g_a += g_D D (1 - D);  g_z~ = g_w w / gamma;  g_zp = -g_z~ / (far - near)
    vertex colour c = sum_k w'_k c_k:  g_w'_k = <g_c, c_k>,  g_c_k = w'_k g_c
    zp = 1 / max(q, ZINV_EPS), q = sum_k w'_k / z_k:  g_q = -g_zp zp^2 (0 where floored),
        g_w'_k += g_q / z_k,  g_z_k = -g_q w'_k / z_k^2
    w' = clip(w, 0, 1) / max(s, WSUM_EPS):  g_clip_k = (g_w'_k - [s >= WSUM_EPS] <g_w', w'>) / max(s, .),
        g_w_k = g_clip_k [0 <= w_k <= 1]
    euclidean a = +-d2 / sigma, d2 = |p - (v_i + t (v_j - v_i))|^2 of the nearest edge (i, j):
        g_v_i = -(1 - t) 2 (p - q) g_d2,  g_v_j = -t 2 (p - q) g_d2 (no term through t: at the
        closest point d d2 / dt = 0, and a clamped t is constant)
    barycentric a = sign(m) m^2 / sigma, m = w_(m_index):  g_w_(m_index) += 2 |m| g_a / sigma
    w_k = cross(r_k+1, r_k+2) / area_c, r_k = v_k - p:  g_e = g_w / area_c,
        g_area_c = -<g_w, w> / area_c (summed per face; 0 where the area is floored)

The clamp, floor and minimum conventions are torch's (inclusive bounds, the lowest index on a tie),
so the result equals autograd through ``terms.py`` up to rounding. Sums into faces and texels use
``sums.add_rows_`` (a fixed order on every device: bit-identical run to run).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ...constants import AREA_EPS, SOFTPLUS_LINEAR, WSUM_EPS, ZINV_EPS
from ...settings import RasterSettings
from .pairs import NEXT, PREV, Colour, Coverage, Faces, _perm, next_prev
from .sums import add_rows_


@dataclass
class PixelFactors:
    """Per-pixel factors of the pair backward, each (N,) or (N, 3); None where a mode has none.

    ``ka``: dLoss/dL (prod alpha, L = sum softplus) or dLoss/d(sum D) (sum alpha); ``u`` = gI / S
    and ``wv`` = <gI, I> / S (softmax RGB); ``g_rgb`` = gI (hard RGB).
    """

    ka: torch.Tensor | None = None
    u: torch.Tensor | None = None
    wv: torch.Tensor | None = None
    g_rgb: torch.Tensor | None = None


def alpha_has_gradient(settings: RasterSettings) -> bool:
    """Whether alpha depends smoothly on the corners: soft coverage with prod or sum alpha."""
    return settings.dist_mode != "hard" and settings.alpha_mode in ("prod", "sum")


def pixel_factors(grad_out: torch.Tensor, settings: RasterSettings, alpha_sum: torch.Tensor | None,
                  rgb: torch.Tensor | None, den: torch.Tensor | None, n_faces: int) -> PixelFactors:  # fmt: skip
    """grad_out (B, C, H, W) of the output; alpha_sum (N,) L or sum D; rgb (N, 3) the output colour;
    den (N,) the softmax denominator S (background included)."""
    c = grad_out.shape[1]
    g = grad_out.permute(0, 2, 3, 1).reshape(-1, c)  # (N, C), pixel-major like the sums
    out = PixelFactors()
    if alpha_has_gradient(settings):
        ga = g[:, c - 1]
        out.ka = ga * torch.exp(-alpha_sum) if settings.alpha_mode == "prod" else ga / n_faces
    if settings.alpha_only:
        return out
    gi = g[:, :3]
    if settings.rgb_mode == "softmax":
        inv = 1.0 / den
        out.u = gi * inv.unsqueeze(1)
        out.wv = (gi * rgb).sum(-1) * inv
    else:
        out.g_rgb = gi.contiguous()
    return out


def _alpha_grad(cov: Coverage, k: PixelFactors, settings: RasterSettings) -> torch.Tensor:
    """dLoss/da (K_a,) through alpha."""
    ka = k.ka.index_select(0, cov.pixel)
    if settings.alpha_mode == "prod":  # softplus' = sigmoid, 1 past the linear threshold (torch's rule)
        return ka * torch.where(cov.a > SOFTPLUS_LINEAR, torch.ones_like(cov.D), cov.D)
    return ka * cov.D * (1 - cov.D)


def _coverage_xy_grad(cov: Coverage, g_a: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
    """Euclidean: dLoss/d(x, y) of the corners (K_a, 3, 2) from dLoss/da through d2."""
    g_d2 = torch.where(cov.inside, g_a, -g_a) * (2.0 / settings.sigma)
    corner = torch.arange(3, device=g_a.device)
    t = cov.t.unsqueeze(1)
    # corner i of the nearest edge (i, i+1) moves the closest point by 1 - t, corner i+1 by t
    share = torch.where(cov.edge.unsqueeze(1) == corner, 1 - t,
                        torch.where((cov.edge.unsqueeze(1) + 1) % 3 == corner, t, torch.zeros_like(t)))  # fmt: skip
    g_off = torch.stack((cov.dx, cov.dy), -1) * (-g_d2).unsqueeze(1)  # (K, 2)
    return share.unsqueeze(-1) * g_off.unsqueeze(1)


def _barycentric_w_grad(cov: Coverage, g_a: torch.Tensor, settings: RasterSettings) -> torch.Tensor:
    """Barycentric: dLoss/dw (K_a, 3) from dLoss/da through m = min w."""
    g_m = g_a * (2.0 / settings.sigma) * cov.m.abs()
    corner = torch.arange(3, device=g_a.device)
    return torch.where(cov.m_index.unsqueeze(1) == corner, g_m.unsqueeze(1), torch.zeros_like(g_m).unsqueeze(1))


def _w_from_edges(rx: torch.Tensor, ry: torch.Tensor, area_c: torch.Tensor, w: torch.Tensor, g_w: torch.Tensor):
    """w_k = cross(r_k+1, r_k+2) / area_c, r = (rx, ry) (K, 3): (dLoss/dr (K, 3, 2), dLoss/darea_c (K,)) from g_w."""
    g_e = g_w / area_c.unsqueeze(1)
    g_area = -(g_w * w).sum(-1) / area_c
    # e_k = rx_k+1 ry_k+2 - ry_k+1 rx_k+2: corner j receives from e_j+2 (as r_k+1) and e_j+1 (as r_k+2)
    (ge1, ge2), (rx1, rx2), (ry1, ry2) = next_prev(g_e), next_prev(rx), next_prev(ry)
    return torch.stack((ge2 * ry1 - ge1 * ry2, ge1 * rx2 - ge2 * rx1), -1), g_area


def _colour_grads(col: Colour, cov: Coverage, k: PixelFactors, settings: RasterSettings):
    """(dLoss/dc (K_r, 3), dLoss/dzp (K_r,) or None, dLoss/da (K_r,) or None) through RGB."""
    if settings.rgb_mode == "hard":
        return k.g_rgb.index_select(0, col.pixel), None, None
    u = k.u.index_select(0, col.pixel)
    g_weight = (u * col.colour).sum(-1) - k.wv.index_select(0, col.pixel)
    g_colour = u * col.weight.unsqueeze(1)
    g_zp = g_weight * col.weight * (-1.0 / (settings.gamma * (settings.far - settings.near)))
    g_a = None
    if cov.D is not None:
        d = cov.D.index_select(0, col.sub)
        g_a = g_weight * col.expo * d * (1 - d)
    return g_colour, g_zp, g_a


def _wn_and_z_grads(col: Colour, faces: Faces, g_colour, g_zp, settings: RasterSettings):
    """(dLoss/dw (K_r, 3) through w' or None, dLoss/dz (K_r, 3) or None)."""
    g_wn = (g_colour.unsqueeze(1) * col.corners).sum(-1) if settings.texture_type == "vertex" else None
    g_z = None
    if g_zp is not None:
        z = faces.z.index_select(0, col.bf)
        g_q = torch.where(col.q >= ZINV_EPS, -g_zp * col.zp * col.zp, torch.zeros_like(g_zp)).unsqueeze(1)
        g_z = -(g_q * (col.wn / z)) / z
        g_wn = g_q / z if g_wn is None else g_wn + g_q / z
    if g_wn is None:
        return None, g_z
    s_c = col.s.clamp(min=WSUM_EPS).unsqueeze(1)
    dot = torch.where(col.s >= WSUM_EPS, (g_wn * col.wn).sum(-1), torch.zeros_like(col.s)).unsqueeze(1)
    g_w = (g_wn - dot) / s_c
    return g_w * ((col.w >= 0) & (col.w <= 1)), g_z


@dataclass
class Accumulators:
    """Gradient sums of one call: ``xy`` (BF, 3, 2) and ``z`` (BF, 3) of the corners, ``area`` (BF,)
    dLoss/darea_c, ``tex`` (B*F*T, 3); each None where not wanted (``xy`` None: no position gradient)."""

    xy: torch.Tensor | None
    z: torch.Tensor | None
    area: torch.Tensor | None
    tex: torch.Tensor | None


def chunk_backward(cov: Coverage, col: Colour | None, faces: Faces, k: PixelFactors, settings: RasterSettings,
                   acc: Accumulators) -> None:  # fmt: skip
    """Add one chunk's gradients into ``acc`` (``acc.xy`` None: no position gradient wanted)."""
    g_a = _alpha_grad(cov, k, settings) if k.ka is not None else None
    g_w_rgb = g_z = None
    if col is not None:
        g_colour, g_zp, g_a_rgb = _colour_grads(col, cov, k, settings)
        if acc.tex is not None:
            if settings.texture_type == "vertex":
                add_rows_(acc.tex, col.rows.reshape(-1), (col.wn.unsqueeze(-1) * g_colour.unsqueeze(1)).reshape(-1, 3))
            else:
                add_rows_(acc.tex, col.rows, g_colour)
        if acc.xy is None:
            return
        if g_a_rgb is not None:
            g_a = torch.zeros_like(cov.a) if g_a is None else g_a
            add_rows_(g_a, col.sub, g_a_rgb)  # rows of sub are distinct: one term each
        g_w_rgb, g_z = _wn_and_z_grads(col, faces, g_colour, g_zp, settings)
    if acc.xy is None:
        return
    if settings.dist_mode == "barycentric" and g_a is not None:
        g_w = _barycentric_w_grad(cov, g_a, settings)
        if g_w_rgb is not None:
            add_rows_(g_w, col.sub, g_w_rgb)
        _add_w_grad(acc, faces, cov.bf, cov.rx, cov.ry, cov.w, g_w)
    elif g_w_rgb is not None:
        sub = col.sub
        _add_w_grad(acc, faces, col.bf, cov.rx.index_select(0, sub), cov.ry.index_select(0, sub), col.w, g_w_rgb)
    if settings.dist_mode == "euclidean" and g_a is not None:
        add_rows_(acc.xy, cov.bf, _coverage_xy_grad(cov, g_a, settings))
    if g_z is not None:
        add_rows_(acc.z, col.bf, g_z)


def _add_w_grad(acc: Accumulators, faces: Faces, bf, rx, ry, w, g_w) -> None:
    g_r, g_area = _w_from_edges(rx, ry, faces.area_c.index_select(0, bf), w, g_w)
    add_rows_(acc.xy, bf, g_r)  # r = v - p: dLoss/dv_xy = dLoss/dr
    add_rows_(acc.area, bf, g_area)


def area_backward(fv: torch.Tensor, area: torch.Tensor, g_area_c: torch.Tensor) -> torch.Tensor:
    """dLoss/d(x, y) (BF, 3, 2) from dLoss/darea_c (BF,) through area = (x1-x0)(y2-y0) - (x2-x0)(y1-y0)
    and its floor (no gradient where floored): dA/dx_k = y_k+1 - y_k+2, dA/dy_k = x_k+2 - x_k+1."""
    g = torch.where((area >= AREA_EPS) | (area <= -AREA_EPS), g_area_c, torch.zeros_like(g_area_c)).unsqueeze(1)
    xy = fv[..., :2]
    n, p = _perm(xy, NEXT), _perm(xy, PREV)
    return torch.stack((n[..., 1] - p[..., 1], p[..., 0] - n[..., 0]), -1) * g.unsqueeze(-1)
