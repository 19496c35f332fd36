"""The torch backend's default path: the pair-list forward of ``pairs.py`` and the hand-written
backward of ``grads.py`` as one ``torch.autograd.Function``.

Passes over the chunks of faces (``binning.chunk_faces`` under ``settings.chunk_mb``):

1. hard RGB only: the winner per pixel (smallest depth, then lowest face index; two loops, as the
   face needs the final depth);
2. sums: L = sum softplus(a) or sum D, hard-alpha hits, the softmax numerator and denominator
   (with the shift m = max(bg_eps, max z~) raised chunk by chunk, earlier sums rescaled: an online
   softmax, so no separate pass for m), the winner's colour;
3. backward: per-pixel factors from the output gradient, then every chunk's pair gradients,
   scatter-added into faces and texels (``grads.chunk_backward``), with the final m.

With one chunk (the usual case) its pair sets are built once and serve every pass (m is then the
spec's max, nothing is rescaled); with several, each pass rebuilds them chunk by chunk, so memory
stays bounded by one chunk.

Double backward: a backward run with grad mode on (``create_graph=True``) recomputes the output
through the autograd reference path (``raster.rasterize_autograd``) and differentiates that, so
the gradient it returns is itself exactly differentiable (``supports_double_backward``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ... import binning
from ...settings import RasterSettings
from . import grads as G
from . import pairs as P
from . import terms as T
from .raster import rasterize_autograd
from .sums import add_rows_

# Bytes of working memory per candidate pair (binning.pair_counts), per byte of the dtype: the pair
# sets kept for the backward, the transients of building them and the per-pixel state. Measured as
# peak RSS of fwd + bwd in one chunk, float32: 83-93 per box pair on sphere1280-b8-{128,256} and
# cow-b4-256, where candidates outnumber box pairs about 1.5 : 1 (so about 60 per candidate).
VALUES_PER_PAIR = 100


def face_ranges(face_vertices: torch.Tensor, settings: RasterSettings) -> list[tuple[int, int]]:
    """Chunks of flat face ids [0, B*F) whose box pairs fit ``settings.chunk_mb``."""
    max_pairs = max(1, int(settings.chunk_mb * 2**20 / (VALUES_PER_PAIR * face_vertices.element_size())))
    return binning.chunk_faces(binning.pair_counts(face_vertices, settings), max_pairs)


@dataclass
class _State:
    """What the forward leaves for the backward. Per pixel (N = B*H*W): ``alpha_sum`` L or sum D,
    ``rgb`` (N, 3) the output colour, ``den`` (N,) the softmax denominator, ``shift`` m, ``zmin`` /
    ``winner`` the hard-RGB depth and face; ``chunks`` the pair sets when there was one chunk."""

    faces: P.Faces
    ranges: list
    shape: tuple[int, int]  # (B, F)
    textures_flat: torch.Tensor
    texels: int
    alpha_sum: torch.Tensor | None = None
    rgb: torch.Tensor | None = None
    den: torch.Tensor | None = None
    shift: torch.Tensor | None = None
    zmin: torch.Tensor | None = None
    winner: torch.Tensor | None = None
    chunks: list | None = None


def _geometry(state: _State, settings: RasterSettings, rng) -> tuple[P.Coverage, P.Colour | None]:
    b, f = state.shape
    cov = P.coverage(state.faces, settings, rng, b, f)
    col = None if settings.alpha_only else P.colour_candidates(cov, state.faces, settings)
    return cov, col


def _shaded(state: _State, settings: RasterSettings, cov: P.Coverage, col: P.Colour | None) -> P.Colour | None:
    """The colour set reduced to the hard winners (hard RGB) and shaded (spec steps 7, 8)."""
    if col is None:
        return None
    if settings.rgb_mode == "hard":
        col = P.winners(col, state.zmin, state.winner)
    P.shade(col, cov, state.textures_flat, state.texels, settings, state.shift)
    return col


def _hard_statistics(state: _State, settings: RasterSettings, chunks, n: int, dtype, device) -> None:
    """Fill state.zmin and state.winner (N,): the hard-RGB winner's depth and face (F: none). The
    winner needs the final depth of its pixel: a second loop over the chunks."""
    state.zmin = torch.full((n,), float("inf"), dtype=dtype, device=device)
    state.winner = torch.full((n,), state.shape[1], dtype=torch.long, device=device)
    for _, col in chunks():
        state.zmin.scatter_reduce_(0, col.pixel, col.zp, "amin")
    for _, col in chunks():
        win = col.zp == state.zmin.index_select(0, col.pixel)
        state.winner.scatter_reduce_(0, col.pixel[win], col.face[win], "amin")


def _raise_shift(state: _State, settings: RasterSettings, col: P.Colour, rgb_num: torch.Tensor,
                 rgb_den: torch.Tensor, first: bool) -> None:  # fmt: skip
    """Softmax shift m over the chunks so far: raised to this chunk's max z~ per pixel, the sums of
    earlier chunks rescaled by exp((m_old - m_new) / gamma) (the online softmax: one pass over the
    chunks; with one chunk m is the spec's max and nothing is rescaled)."""
    raised = state.shift.scatter_reduce(0, col.pixel, T.normalized_depth(col, settings), "amax")
    if not first:
        scale = torch.exp((state.shift - raised) / settings.gamma)
        rgb_num.mul_(scale.unsqueeze(1))
        rgb_den.mul_(scale)
    state.shift = raised


def forward_pass(fv: torch.Tensor, textures: torch.Tensor | None, settings: RasterSettings,
                 keep_chunks: bool) -> tuple[torch.Tensor, _State]:  # fmt: skip
    """fv (B, F, 3, 3), textures (B, F, T, 3) or None (alpha only), both detached -> (rgba (B, 4, H, W)
    or alpha (B, 1, H, W), the state the backward needs). ``keep_chunks``: keep a lone chunk's pair
    sets for the backward."""
    b, f = fv.shape[:2]
    h, w = settings.height, settings.width
    n = b * h * w
    kw = dict(dtype=fv.dtype, device=fv.device)
    alpha_only = settings.alpha_only
    state = _State(
        faces=P.face_terms(fv), ranges=face_ranges(fv, settings), shape=(b, f),
        textures_flat=fv.new_zeros(0, 3) if alpha_only else textures.reshape(-1, 3),
        texels=0 if alpha_only else textures.shape[2],
    )  # fmt: skip
    lone = [_geometry(state, settings, state.ranges[0])] if len(state.ranges) == 1 else None

    def chunks():
        return iter(lone) if lone is not None else (_geometry(state, settings, rng) for rng in state.ranges)

    softmax = settings.rgb_mode == "softmax" and not alpha_only
    if settings.rgb_mode == "hard" and not alpha_only:
        _hard_statistics(state, settings, chunks, n, **kw)
    if softmax:
        state.shift = torch.full((n,), settings.bg_eps, **kw)
    needs_hits = settings.alpha_mode == "hard" or (settings.alpha_mode == "prod" and settings.dist_mode == "hard")
    count = torch.zeros(n, **kw) if needs_hits else None
    soft_alpha = settings.dist_mode != "hard" and settings.alpha_mode == "prod"
    alpha_sum = torch.zeros(n, **kw)
    rgb_num = torch.zeros(n, 3, **kw)
    rgb_den = torch.zeros(n, **kw)
    kept = []
    for i, (cov, col) in enumerate(chunks()):
        if soft_alpha:
            add_rows_(alpha_sum, cov.pixel, P.neg_log_transmittance(cov))
        elif settings.alpha_mode == "sum":
            add_rows_(alpha_sum, cov.pixel, P.coverage_value(cov))
        if needs_hits:
            pix = cov.pixel[P.hits(cov, settings)]
            add_rows_(count, pix, torch.ones(pix.shape, **kw))
        if softmax:
            _raise_shift(state, settings, col, rgb_num, rgb_den, first=i == 0)
        col = _shaded(state, settings, cov, col)
        if col is not None:
            if softmax:
                add_rows_(rgb_num, col.pixel, col.weight.unsqueeze(-1) * col.colour)
                add_rows_(rgb_den, col.pixel, col.weight)
            else:
                add_rows_(rgb_num, col.pixel, col.colour)
        if keep_chunks and lone is not None:
            kept.append((cov, col))
    state.chunks = kept if kept else None
    state.alpha_sum = alpha_sum
    # alpha (step 4)
    if soft_alpha:
        alpha = -torch.expm1(-alpha_sum)
    elif settings.alpha_mode == "sum":
        alpha = alpha_sum / f
    else:
        alpha = (count > 0).to(fv.dtype)
    if alpha_only:
        return alpha.reshape(b, 1, h, w), state
    # rgb (step 8)
    bg = torch.tensor(settings.background, **kw)
    if settings.rgb_mode == "softmax":
        bg_weight = torch.exp((settings.bg_eps - state.shift) / settings.gamma)
        state.den = rgb_den + bg_weight
        rgb = (rgb_num + bg_weight.unsqueeze(-1) * bg) / state.den.unsqueeze(-1)
    else:
        rgb = torch.where((state.winner < f).unsqueeze(-1), rgb_num, bg.expand(n, 3))
    state.rgb = rgb
    rgba = torch.cat((rgb, alpha.unsqueeze(-1)), dim=-1)
    return rgba.reshape(b, h, w, 4).permute(0, 3, 1, 2).contiguous(), state


def _has_position_gradient(settings: RasterSettings) -> bool:
    """Whether the output depends smoothly on the corners somewhere (else their gradient is 0)."""
    if G.alpha_has_gradient(settings):
        return True
    return not settings.alpha_only and (settings.rgb_mode == "softmax" or settings.texture_type == "vertex")


def backward_pass(state: _State, settings: RasterSettings, grad_out: torch.Tensor, need_fv: bool,
                  need_tex: bool) -> tuple[torch.Tensor | None, torch.Tensor | None]:  # fmt: skip
    """grad_out (B, C, H, W) -> (dLoss/dfv (B, F, 3, 3) or None, dLoss/dtextures (B * F * T, 3) or None)."""
    b, f = state.shape
    fv = state.faces.fv
    need_fv_pairs = need_fv and _has_position_gradient(settings)
    need_tex = need_tex and not settings.alpha_only
    kw = dict(dtype=fv.dtype, device=fv.device)
    n_bf = fv.shape[0]
    acc = G.Accumulators(
        xy=torch.zeros(n_bf, 3, 2, **kw) if need_fv_pairs else None,
        z=torch.zeros(n_bf, 3, **kw) if need_fv_pairs else None,
        area=torch.zeros(n_bf, **kw) if need_fv_pairs else None,
        tex=torch.zeros_like(state.textures_flat) if need_tex else None,
    )  # fmt: skip
    if need_fv_pairs or need_tex:
        k = G.pixel_factors(grad_out, settings, state.alpha_sum, state.rgb, state.den, f)
        if state.chunks is not None:
            chunks = state.chunks
        else:
            chunks = ((cov, _shaded(state, settings, cov, col))
                      for cov, col in (_geometry(state, settings, rng) for rng in state.ranges))  # fmt: skip
        for cov, col in chunks:
            G.chunk_backward(cov, col, state.faces, k, settings, acc)
    grad_fv = None
    if need_fv:
        if acc.xy is None:
            grad_fv = torch.zeros_like(fv)
        else:
            grad_fv = torch.cat((acc.xy + G.area_backward(fv, state.faces.area, acc.area), acc.z.unsqueeze(-1)), -1)
        grad_fv = grad_fv.view(b, f, 3, 3)
    return grad_fv, acc.tex


class _Rasterize(torch.autograd.Function):
    """face_vertices (B, F, 3, 3), textures (B, F, T, 3) or None (alpha only) -> the output of
    :func:`rasterize`; the backward of ``grads.py``, or autograd's under ``create_graph=True``."""

    @staticmethod
    def forward(ctx, face_vertices, textures, settings):
        tex = None if textures is None else textures.detach()
        out, state = forward_pass(face_vertices.detach(), tex, settings, keep_chunks=any(ctx.needs_input_grad[:2]))
        ctx.settings, ctx.state = settings, state
        ctx.save_for_backward(face_vertices, textures)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        need_fv, need_tex = ctx.needs_input_grad[:2]
        face_vertices, textures = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph=True: a differentiable gradient, through autograd
            return (*_autograd_gradient(face_vertices, textures, ctx.settings, grad_out, need_fv, need_tex), None)
        grad_fv, grad_tex = backward_pass(ctx.state, ctx.settings, grad_out, need_fv, need_tex)
        if grad_tex is not None:
            grad_tex = grad_tex.view_as(textures)
        return grad_fv, (grad_tex if need_tex else None), None


def _autograd_gradient(face_vertices, textures, settings, grad_out, need_fv: bool, need_tex: bool):
    """(dLoss/dfv, dLoss/dtextures) as a graph: autograd through the reference path, recomputed."""
    inputs = [x for x, need in ((face_vertices, need_fv), (textures, need_tex)) if need]
    out = rasterize_autograd(face_vertices, textures, settings)
    grads = iter(torch.autograd.grad(out, inputs, grad_out, create_graph=True, allow_unused=True))
    result = []
    for x, need in ((face_vertices, need_fv), (textures, need_tex)):
        g = next(grads) if need else None
        result.append(torch.zeros_like(x) if need and g is None else g)
    return result


def rasterize(face_vertices: torch.Tensor, textures: torch.Tensor | None, settings: RasterSettings) -> torch.Tensor:
    """face_vertices (B, F, 3, 3), textures (B, F, T, 3) -> rgba (B, 4, H, W) (see ``renderers.rasterize``);
    with ``settings.alpha_only``, textures None -> alpha (B, 1, H, W).

    The same function as :func:`raster.rasterize_autograd`, with the same output up to the last
    bit or two (see ``pairs.py``), differentiable w.r.t. both inputs through the hand-written backward.
    """
    return _Rasterize.apply(face_vertices, textures, settings)
