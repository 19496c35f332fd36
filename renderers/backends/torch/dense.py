"""The naive dense formulation: every pixel against every face as one batched tensor expression.

This is the "no engineering" baseline of the benchmarks and a second, structurally different
evaluation of ``terms.py`` for the tests: no pair lists, no scatter, no statistics pass. It only
chunks pixels (each chunk under activation checkpointing) so that memory fits. It is slow:
O(B * H * W * F).
"""

from __future__ import annotations

import torch
from torch.utils.checkpoint import checkpoint

from ... import binning
from ...settings import RasterSettings
from . import terms as T

# Broadcast (B, P, F) values a chunk may hold with autograd's saved tensors.
VALUES_PER_ELEMENT = 200


def _pixel_chunk(fv: torch.Tensor, tex: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor,
                 settings: RasterSettings) -> torch.Tensor:  # fmt: skip
    """fv (B, F, 3, 3), tex (B, F, T, 3) or None, rows/cols (P,) -> rgba (B, P, 4) (alpha (B, P, 1)
    with ``settings.alpha_only``)."""
    b, f = fv.shape[:2]
    dtype = fv.dtype
    px = binning.pixel_x(cols, settings, dtype).view(1, -1, 1)
    py = binning.pixel_y(rows, settings, dtype).view(1, -1, 1)
    v = fv.unsqueeze(1)  # (B, 1, F, 3, 3)
    t = T.pair_terms(v, px, py, settings)  # (B, P, F)
    x, y, z = fv[..., 0].unsqueeze(1), fv[..., 1].unsqueeze(1), fv[..., 2].unsqueeze(1)
    grow = settings.sqrt_threshold
    in_box = (
        (px >= x.amin(-1) - grow) & (px <= x.amax(-1) + grow) & (py >= y.amin(-1) - grow) & (py <= y.amax(-1) + grow)
    )
    valid = (z > 0).all(-1)
    t.keep = t.keep & in_box & valid
    t.inside01 = t.inside01 & t.keep
    # alpha
    if settings.alpha_mode == "prod":
        alpha = t.keep.any(-1).to(dtype) if settings.dist_mode == "hard" else -torch.expm1(
            -T.neg_log_transmittance(t).sum(-1))
    elif settings.alpha_mode == "sum":
        alpha = T.coverage(t, settings).sum(-1) / f
    else:
        hit = t.keep if settings.dist_mode == "hard" else t.keep & (t.a > 0)
        alpha = hit.any(-1).to(dtype)
    if settings.alpha_only:
        return alpha.unsqueeze(-1)
    t.rgb_ok = t.rgb_ok & t.keep
    # colours of every (pixel, face)
    p = rows.numel()
    face_flat = (torch.arange(b, device=fv.device).view(b, 1, 1) * f + torch.arange(f, device=fv.device)).expand(b, p, f)
    colour = T.gather_colour(t, tex.reshape(-1, 3), face_flat, settings, tex.shape[2])  # (B, P, F, 3)
    bg = torch.tensor(settings.background, dtype=dtype, device=fv.device)
    if settings.rgb_mode == "softmax":
        zt = T.normalized_depth(t, settings)
        m = torch.where(t.rgb_ok, zt, torch.full_like(zt, -float("inf"))).amax(-1).clamp(min=settings.bg_eps).detach()
        # mask the exponent, not only its result: faces outside the sum (back faces, say) may sit
        # above the shift m, and exp of their exponent would overflow to inf, whose unused
        # gradient (0 * inf) is NaN
        expo = torch.where(t.rgb_ok, (zt - m.unsqueeze(-1)) / settings.gamma, torch.zeros_like(zt))
        wgt = torch.where(t.rgb_ok, T.coverage(t, settings) * torch.exp(expo), torch.zeros_like(zt))
        bgw = torch.exp((settings.bg_eps - m) / settings.gamma)
        rgb = ((wgt.unsqueeze(-1) * colour).sum(-2) + bgw.unsqueeze(-1) * bg) / (wgt.sum(-1) + bgw).unsqueeze(-1)
    else:
        cand = t.inside01 & t.rgb_ok
        zc = torch.where(cand, t.zp.detach(), torch.full_like(t.zp, float("inf")))
        best = zc.argmin(-1)  # first (lowest index) minimum
        has = cand.any(-1, keepdim=True)
        chosen = colour.gather(2, best.view(b, p, 1, 1).expand(b, p, 1, 3)).squeeze(2)
        rgb = torch.where(has, chosen, bg.expand(b, p, 3))
    return torch.cat((rgb, alpha.unsqueeze(-1)), -1)


def dense_rasterize(face_vertices: torch.Tensor, textures: torch.Tensor, settings: RasterSettings,
                    pixel_subset: torch.Tensor | None = None, checkpoint_chunks: bool = True) -> torch.Tensor:  # fmt: skip
    """The spec's function, densely: face_vertices (B, F, 3, 3), textures (B, F, T, 3) -> rgba (B, 4, H, W).

    With ``pixel_subset`` (P,) flat pixel indices r * W + c, returns (B, 4, P) for those pixels
    only (used to estimate the dense cost of large cases from a timed subset). With
    ``settings.alpha_only``, textures None and C = 1 channel instead of 4.
    """
    b, f = face_vertices.shape[:2]
    h, w = settings.height, settings.width
    idx = torch.arange(h * w, device=face_vertices.device) if pixel_subset is None else pixel_subset
    rows, cols = torch.div(idx, w, rounding_mode="floor"), idx % w
    per_pixel = b * f * VALUES_PER_ELEMENT * face_vertices.element_size()
    step = max(1, int(settings.chunk_mb * 2**20 // per_pixel))
    outs = []
    for s in range(0, idx.numel(), step):
        r, c = rows[s : s + step], cols[s : s + step]
        if checkpoint_chunks and torch.is_grad_enabled():
            outs.append(checkpoint(_pixel_chunk, face_vertices, textures, r, c, settings, use_reentrant=False))
        else:
            outs.append(_pixel_chunk(face_vertices, textures, r, c, settings))
    out = torch.cat(outs, 1).permute(0, 2, 1)
    return out if pixel_subset is not None else out.reshape(b, settings.out_channels, h, w)
