"""The per-pixel passes of the "drjit" backend: sums, maxima and minima over the pairs of a pixel.

Per pixel, sums use ``scatter_add`` (the softplus sum or D sum of alpha, the two softmax sums),
maxima and minima ``scatter_reduce`` without gradients (the softmax shift, the z-buffer winner):

- :func:`forward`: the common modes (``backward.supported``) without AD, as frozen phases
  (``freeze.run``), leaving a :class:`PixelState` for the hand-written backward;
- :func:`rasterize`: every mode, recording Dr.Jit's AD graph where an input has gradients on;
- :func:`forward_alpha` / :func:`alpha`: the same for ``channels="alpha"``: pass 1's alpha sum
  alone (no softmax shift, no depth, no pass 2);
- :func:`zbuffer`: the hard winner of each pixel (smallest depth, then lowest face id).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import drjit as dr

from .arrays import PIXEL_MODE, Consts, Dims, Types, div_small, opaque, padded
from .freeze import run
from .pairs import Candidates, PairArrays, eval_with_pairs, find_pairs, pairs_of
from .terms import Terms, coverage, face_colour, gather_face, pair_terms, softplus, texel_base


def plane_index(t: Types, dims: Dims, n_pixels: int, hw: int):
    """Per pixel p = b*H*W + q: the index of its first plane in a (B, 4, H, W) array,
    b*4*H*W + q = p + 3*H*W*b (the image batch b without integer division where it is exact in
    floating point, see ``arrays.div_small``); plane k is at this + k*H*W."""
    lane = dr.arange(t.UInt32, n_pixels)
    if n_pixels == hw:  # one image
        return lane
    if n_pixels < 2**24:
        batch = t.UInt32(div_small(t.Int32, t.Float, t.Int32(lane), dims.hw_i, dims.hw_f))
    else:
        batch = lane // dims.hw_u
    return lane + batch * dims.planes[2]


def crop(t: Types, x, n: int):
    """The first n entries of a (padded) per-pixel array (a gather fused into its consumers)."""
    return x if dr.width(x) == n else dr.gather(type(x), x, dr.arange(t.UInt32, n))


def _targets(t: Types, n: int, count: int, value: float = 0.0, kind=None):
    """``count`` evaluated per-pixel arrays filled with ``value``. Allocating (evaluating) every
    scatter target *before* the scatters lets Dr.Jit fuse all scatters of one pass into one
    kernel; a target created between scatters would flush the queue and split it."""
    kind = kind or t.Float
    n = padded(n)
    out = [dr.full(kind, value, n) for _ in range(count)]
    dr.make_opaque(*out)
    return out


def packet_entry(t: Types, packed, n: int, stride: int, k: int = 0):
    """Entry k of each of the first n packets of ``stride`` values in ``packed`` (a gather fused
    into its consumers). Per-pixel sums are accumulated as packets of 2 or 4 per pixel (pixel p's
    at stride p .. stride p + stride - 1): a packet scatter-add (``PIXEL_MODE``) is one vector
    read-modify-write per lane, where scalar ones each loop over the distinct pixels of a SIMD
    packet (all distinct where the lanes are one face's pairs) with a horizontal sum each."""
    return dr.gather(type(packed), packed, dr.arange(t.UInt32, n) * stride + k)


def add(target, value, index, active, mode=None):
    """``dr.scatter_add`` into a per-pixel target (``PIXEL_MODE`` unless ``mode`` says otherwise)."""
    dr.scatter_add(target, value, index, active, mode=PIXEL_MODE if mode is None else mode)


# Pass 1's alpha statistic of pixel p is entry 2p of its target (2p + 1 stays 0): see packet_entry.
ALPHA_STRIDE = 2


def _alpha_target(t: Types, n_pixels: int):
    (acc,) = _targets(t, ALPHA_STRIDE * n_pixels, 1)
    return acc


def alpha_stat(t: Types, acc, n_pixels: int):
    """The per-pixel alpha statistic (n_pixels,) from pass 1's target acc (:func:`_alpha_target`)."""
    return packet_entry(t, acc, n_pixels, ALPHA_STRIDE)


def _alpha_sum(t: Types, acc, terms: Terms, d, pixel, settings):
    """Pass 1's alpha statistic (step 4) scattered into acc (:func:`_alpha_target`)."""
    amode, dmode = settings.alpha_mode, settings.dist_mode
    active = terms.keep
    if amode == "prod" and dmode != "hard":
        value = -softplus(terms.a)
    elif amode == "sum":
        value = d
    else:  # prod with hard coverage: any face not skipped; hard alpha: any D > 0.5
        value = t.Float(1.0)
        if amode == "hard":
            active = active & (dr.detach(d) > 0.5)
    dr.scatter_add(acc, t.Array2(value, 0.0), pixel, active, mode=PIXEL_MODE)


def _alpha_of(t: Types, acc, settings, n_faces_f):
    """Alpha from the (cropped) pass-1 statistic; n_faces_f: F as an opaque Float."""
    if settings.alpha_mode == "prod" and settings.dist_mode != "hard":
        return 1.0 - dr.exp(acc)
    if settings.alpha_mode == "sum":
        return acc / n_faces_f
    return dr.select(acc > 0, t.Float(1.0), 0.0)


# A pair's code (UInt32, from pass 1): bits 0-1 its class (RGB: reaches RGB, ALPHA: kept for
# alpha only, 0: skipped); in euclidean mode also bits 2-3 the edge of its d2
# (``terms.nearest_edge``) and bit 4 the strict inside test, so that the backward recomputes that
# one edge's segment and reuses the forward's inside test bit for bit. (A UInt32, not Bool
# outputs: a Bool output makes the pass-1 kernel much slower.)
RGB, ALPHA = 2, 1
SUMS = 4  # the softmax sums per pixel: S0 (without the background), S0 r, S0 g, S0 b
_EDGE_SHIFT, _INSIDE_BIT = 2, 16


def pair_code(t: Types, terms: Terms, rgb: bool):
    """Each pair's code (see above); ``rgb`` False: the class is ALPHA where kept (alpha only)."""
    one = t.UInt32(ALPHA)
    code = dr.select(terms.keep, one, 0)
    if rgb:
        code = dr.select(terms.rgb_ok, t.UInt32(RGB), code)
    if terms.edge is not None:
        code = code | (terms.edge << _EDGE_SHIFT) | dr.select(terms.inside, t.UInt32(_INSIDE_BIT), 0)
    return code


def code_class(code):
    """RGB, ALPHA or 0 from a :func:`pair_code`."""
    return code & 3


def code_edge(code):
    """The edge of d2 (UInt32 0, 1, 2) from a euclidean :func:`pair_code`."""
    return (code >> _EDGE_SHIFT) & 3


def code_inside(code):
    """The strict inside test (Bool) from a euclidean :func:`pair_code`."""
    return (code & _INSIDE_BIT) != 0


def _softmax_shift(t: Types, terms: Terms, d, pairs: PairArrays, c: Consts, settings, n_pixels: int, texels: int,
                   keep_terms: bool):  # fmt: skip
    """Pass 1's softmax part: the shift target (a per-pixel max of z~), each pair's code (2
    reaches RGB, 1 kept for alpha only, 0 skipped: a Bool output makes this kernel much slower)
    and, where ``keep_terms`` (no AD), what pass 2 needs per pair (D, z~ and the colour key)
    instead of pass 2 recomputing the pair's terms."""
    zt = (c.far - terms.zp) / c.depth_range
    (shift,) = _targets(t, n_pixels, 1, settings.bg_eps)  # a memset: no kernel per value
    dr.scatter_reduce(dr.ReduceOp.Max, shift, dr.detach(zt), pairs.pixel, terms.rgb_ok, mode=PIXEL_MODE)
    code = pair_code(t, terms, True)
    kept = []
    if keep_terms:
        kept = [dr.detach(d), dr.detach(zt)]
        if settings.texture_type == "vertex":
            kept += [dr.detach(w) for w in terms.wn]
        else:
            kept.append(texel_base(t, pairs.bf, terms.wn, texels, c))
    return shift, code, kept


def _softmax_sums_kept(t: Types, tex, pairs: PairArrays, kept, sel, shift, c: Consts, settings, n_pixels: int):
    """Pass 2 from the kept per-pair terms, over the pairs ``sel`` that reach RGB (None: no pair)
    -> the 4 per-pixel softmax sums (S0 without the background, then S0 rgb), cropped to n_pixels,
    from one packet of 4 per pixel (see :func:`packet_entry`)."""
    (packed,) = _targets(t, SUMS * n_pixels, 1)
    if sel is not None:
        pixel2 = dr.gather(t.UInt32, pairs.pixel, sel)
        d2, zt2 = dr.gather(t.Float, kept[0], sel), dr.gather(t.Float, kept[1], sel)
        if settings.texture_type == "vertex":
            base = dr.gather(t.UInt32, pairs.bf, sel) * 9
            wn2 = [dr.gather(t.Float, w, sel) for w in kept[2:5]]
            col = [sum(wn2[k] * dr.gather(t.Float, tex, base + (3 * k + ch)) for k in range(3)) for ch in range(3)]
        else:
            base = dr.gather(t.UInt32, kept[2], sel)
            col = [dr.gather(t.Float, tex, base + ch) for ch in range(3)]
        e = d2 * dr.exp((zt2 - dr.gather(t.Float, shift, pixel2)) / c.gamma)
        dr.scatter_add(packed, t.Array4(e, e * col[0], e * col[1], e * col[2]), pixel2, mode=PIXEL_MODE)
    dr.eval(packed)
    return [packet_entry(t, packed, n_pixels, SUMS, k) for k in range(SUMS)]


def _softmax_rgb(t: Types, sums, shift, c: Consts, n_pixels: int):
    """(S0, rgb) per pixel from the 4 softmax sums (evaluated, padded or cropped) and the shift."""
    sums = [crop(t, x, n_pixels) for x in sums]
    e_bg = dr.exp((c.bg_eps - crop(t, shift, n_pixels)) / c.gamma)
    s0 = sums[0] + e_bg
    # s0 > 0 in exact arithmetic (the background term); it is 0 only where the shift came from a pair
    # that pass 2 decided the other way (a pixel exactly on an edge, where separately compiled
    # kernels may round the inside test differently) and the background underflowed against it:
    # no face of pass 2's sum is there, so the pixel is the background's
    safe = s0 > 0
    rgb = tuple(dr.select(safe, (sums[ch + 1] + e_bg * c.bg[ch]) / dr.select(safe, s0, 1.0), c.bg[ch])
                for ch in range(3))  # fmt: skip
    return s0, rgb


def rasterize(t: Types, fv, tex, pairs: PairArrays, settings, c: Consts, n_pixels: int, n_faces: int, texels: int):
    """Per-pixel (r, g, b, alpha) Float arrays of length n_pixels = B*H*W, AD recorded where fv
    or tex has gradients enabled: the modes outside ``backward.supported`` (those inside take
    :func:`forward`; this function serves them as well).

    Kernels: [pass 1] alpha sum + softmax shift (max) or z-buffer depth (min); [hard RGB only]
    winner's face id (min); [pass 2] the softmax sums or the winner's colour; then one small
    per-pixel kernel per output.
    """
    if dr.width(pairs.bf) == 0:  # nothing reaches any pixel: background, alpha 0, no gradient
        return background(t, settings, n_pixels)
    v = gather_face(t, fv, pairs.bf)
    terms = pair_terms(t, v, pairs.px, pairs.py, c, settings)
    pixel = pairs.pixel
    d = coverage(t, terms, settings)
    softmax = settings.rgb_mode == "softmax"

    # Pass 1: alpha (step 4) and the per-pixel statistic RGB needs -----------------------------
    acc = _alpha_target(t, n_pixels)
    _alpha_sum(t, acc, terms, d, pixel, settings)
    if softmax:
        keep_terms = not (dr.grad_enabled(fv) or dr.grad_enabled(tex))
        shift, code, kept = _softmax_shift(t, terms, d, pairs, c, settings, n_pixels, texels, keep_terms)
        eval_with_pairs(pairs, acc, shift, code, *kept)
    else:
        zmin, fmin, has = zbuffer(t, terms, pairs, n_pixels, extra=(acc,))
    alpha = _alpha_of(t, alpha_stat(t, acc, n_pixels), settings, opaque(t.Float, float(n_faces)))

    # Pass 2: RGB (step 8) ------------------------------------------------------------------------
    if softmax:
        # only the pairs that reach RGB (about half of them on a closed mesh: back faces drop out),
        # recomputed from the face arrays so that AD sees a second, smaller graph
        sel = dr.compress(code_class(code) == RGB)
        if kept:
            sums = _softmax_sums_kept(t, tex, pairs, kept, sel if dr.width(sel) else None, shift, c, settings, n_pixels)
        else:
            sums = _targets(t, n_pixels, SUMS)
            if dr.width(sel) > 0:
                bf2, pixel2 = dr.gather(t.UInt32, pairs.bf, sel), dr.gather(t.UInt32, pixel, sel)
                v2 = gather_face(t, fv, bf2)
                terms2 = pair_terms(t, v2, dr.gather(t.Float, pairs.px, sel), dr.gather(t.Float, pairs.py, sel), c, settings)
                d2 = coverage(t, terms2, settings)
                zt2 = (c.far - terms2.zp) / c.depth_range
                col = face_colour(t, tex, bf2, terms2.wn, settings, texels, c)
                ok = terms2.rgb_ok
                m = dr.gather(t.Float, shift, pixel2)
                arg = dr.select(ok, (zt2 - m) / c.gamma, 0.0)
                e = dr.select(ok, d2 * dr.exp(arg), 0.0)
                add(sums[0], e, pixel2, ok)
                for ch in range(3):
                    add(sums[ch + 1], e * col[ch], pixel2, ok)
            dr.eval(*sums)
        _, rgb = _softmax_rgb(t, sums, shift, c, n_pixels)
    else:
        rgb, _ = _winner_rgb(t, tex, terms, pairs, zmin, fmin, has, settings, texels, c, n_pixels)
    return rgb + (alpha,)


def background(t: Types, settings, n_pixels: int):
    """The (r, g, b, alpha) of an image that no pair reaches."""
    return tuple(dr.full(t.Float, v, n_pixels) for v in settings.background) + (dr.zeros(t.Float, n_pixels),)


def pack(t: Types, outs, dims: Dims, n_pixels: int, hw: int):
    """The 4 per-pixel outputs written into one (B, 4, H, W) array, in the kernel that computes
    them (the writes are disjoint: ``NoConflicts`` keeps them in one kernel)."""
    packed = dr.zeros(t.Float, 4 * n_pixels)
    base = plane_index(t, dims, n_pixels, hw)
    for k, o in enumerate(outs):
        dr.scatter(packed, o, base + dims.planes[k - 1] if k else base, mode=dr.ReduceMode.NoConflicts)
    return packed


# The common modes without AD (``backward.supported``: euclidean, prod / sum alpha, softmax or
# hard RGB). The same passes as :func:`rasterize` (softmax: with ``keep_terms``), as frozen
# phases (``freeze.run``).


class Modes(NamedTuple):
    """The settings the traced code of the frozen passes depends on (part of their key), without
    the scalars that enter as opaque values: a new sigma must not record the phases again."""

    dist_mode: str
    alpha_mode: str
    rgb_mode: str
    texture_type: str
    double_sided: bool
    bg_eps: float  # the softmax shift's initial value (a memset)
    channels: str  # "rgba" or "alpha"


def modes_of(settings) -> Modes:
    return Modes(settings.dist_mode, settings.alpha_mode, settings.rgb_mode, settings.texture_type,
                 settings.double_sided, settings.bg_eps, settings.channels)  # fmt: skip


@dataclass
class PixelState:
    """What a forward pass of the common modes leaves for the hand-written backward. With hard
    RGB, ``sel_rgb`` holds the winners (one pair per covered pixel), ``sel_alpha`` every kept
    pair (alpha sums over all of them) and there is no softmax state (None, ())."""

    pairs: PairArrays
    acc: object  # pass 1's target: -sum softplus(a) (prod) or sum D (sum), see alpha_stat
    shift: object  # softmax shift m (padded)
    s0: object  # softmax denominator (background included)
    rgb: tuple
    sel_rgb: object  # indices of the pairs that reach RGB
    sel_alpha: object  # indices of the pairs kept for alpha only
    code: object  # each pair's pair_code


def _pass1_phase(static, fv, tex, cand: Candidates, c: Consts, dims: Dims):
    """The pairs, pass 1 (alpha statistic, softmax shift, the kept per-pair terms) and the masks
    of the pairs that reach RGB and (with ``want_alpha``) of those kept for alpha only."""
    t, modes, small, n_pixels, texels, want_alpha = static
    pairs = pairs_of(t, cand, c, dims, small)
    terms = pair_terms(t, gather_face(t, fv, pairs.bf), pairs.px, pairs.py, c, modes)
    d = coverage(t, terms, modes)
    acc = _alpha_target(t, n_pixels)
    _alpha_sum(t, acc, terms, d, pairs.pixel, modes)
    shift, code, kept = _softmax_shift(t, terms, d, pairs, c, modes, n_pixels, texels, True)
    eval_with_pairs(pairs, acc, shift, code, *kept)
    cls = code_class(code)
    masks = (cls == RGB, cls == ALPHA) if want_alpha else (cls == RGB,)
    dr.eval(*masks)  # one kernel for both
    return pairs, acc, shift, tuple(kept), code, masks


def _pass2_phase(static, tex, pairs: PairArrays, kept, sel, acc, shift, c: Consts, dims: Dims):
    """Pass 2 (the softmax sums over the pairs ``sel`` that reach RGB, if any) and the outputs:
    the packed (4, B, H, W) image and (``want_state``) S0 and rgb for the backward."""
    t, modes, n_pixels, hw, want_state = static
    sums = _softmax_sums_kept(t, tex, pairs, kept, sel, shift, c, modes, n_pixels)
    s0, rgb = _softmax_rgb(t, sums, shift, c, n_pixels)
    alpha = _alpha_of(t, alpha_stat(t, acc, n_pixels), modes, dims.n_faces_f)
    packed = pack(t, rgb + (alpha,), dims, n_pixels, hw)
    out = (packed, s0, rgb) if want_state else (packed,)
    dr.eval(out)  # one kernel (where frozen, the outputs are evaluated anyway)
    return out


def _hard_phase(static, fv, tex, cand: Candidates, c: Consts, dims: Dims):
    """Hard RGB: the pairs, pass 1 (the alpha statistic, each pair's code, the z-buffer depth),
    the winner's face, then the winner's colour and the packed (B, 4, H, W) image; with
    ``want_state`` also the masks of the kept pairs and of the winners (one per covered pixel)."""
    t, modes, small, n_pixels, hw, texels, want_state = static
    pairs = pairs_of(t, cand, c, dims, small)
    terms = pair_terms(t, gather_face(t, fv, pairs.bf), pairs.px, pairs.py, c, modes)
    acc = _alpha_target(t, n_pixels)
    _alpha_sum(t, acc, terms, coverage(t, terms, modes), pairs.pixel, modes)
    code = pair_code(t, terms, False)
    zmin, fmin, has = zbuffer(t, terms, pairs, n_pixels, extra=(acc, code))
    kept = (code_class(code) == ALPHA,) if want_state else ()
    rgb, win = _winner_rgb(t, tex, terms, pairs, zmin, fmin, has, modes, texels, c, n_pixels, kept, want_state)
    alpha = _alpha_of(t, alpha_stat(t, acc, n_pixels), modes, dims.n_faces_f)
    packed = pack(t, rgb + (alpha,), dims, n_pixels, hw)
    dr.eval(packed)
    return (packed, pairs, acc, code, *kept, win) if want_state else (packed,)


def forward(t: Types, fv, tex, settings, c: Consts, dims: Dims, n_bf: int, n_pixels: int, texels: int,
            want_state: bool):  # fmt: skip
    """The common modes without AD: (packed (B, 4, H, W) rgba, :class:`PixelState` or None).
    fv, tex: flat arrays without gradients. Softmax: four frozen phases (boxes, row spans,
    pass 1, pass 2) between the two readbacks of find_pairs and the two compresses; hard RGB:
    three (boxes, row spans, :func:`_hard_phase`)."""
    cand = find_pairs(t, fv, c, n_bf, cull=settings.dist_mode == "euclidean")
    hw = settings.height * settings.width
    if cand is None:
        packed = pack(t, background(t, settings, n_pixels), dims, n_pixels, hw)
        return packed, (PixelState(None, None, None, None, (), None, None, None) if want_state else None)
    modes = modes_of(settings)
    n_kept = dr.width(cand.span)
    widths = (dr.width(cand.spans.cnt), n_kept)
    if settings.rgb_mode == "hard":
        out = run(_hard_phase, (t, modes, n_bf < 2**24, n_pixels, hw, texels, want_state), fv, tex, cand, c, dims,
                  widths=widths)  # fmt: skip
        if not want_state:
            return out[0], None
        packed, pairs, acc, code, kept, win = out
        return packed, PixelState(pairs, acc, None, None, (), dr.compress(win), dr.compress(kept), code)
    pairs, acc, shift, kept, code, masks = run(_pass1_phase, (t, modes, n_bf < 2**24, n_pixels, texels, want_state),
                                         fv, tex, cand, c, dims, widths=widths)  # fmt: skip
    sel_rgb = dr.compress(masks[0])
    sel_alpha = dr.compress(masks[1]) if want_state else None
    n_sel = dr.width(sel_rgb)
    out = run(_pass2_phase, (t, modes, n_pixels, hw, want_state), tex, pairs, kept, sel_rgb if n_sel else None,
              acc, shift, c, dims, widths=(n_kept, n_sel) if n_sel else (n_kept,))  # fmt: skip
    if not want_state:
        return out[0], None
    packed, s0, rgb = out
    return packed, PixelState(pairs, acc, shift, s0, rgb, sel_rgb, sel_alpha, code)


# Alpha only (channels="alpha") ------------------------------------------------------------------


@dataclass
class AlphaState:
    """What an alpha-only forward pass of the hand-written modes leaves for their backward."""

    pairs: PairArrays | None  # None: no pair
    acc: object  # pass 1's target: -sum softplus(a) (prod) or sum D (sum), see alpha_stat
    sel: object  # indices of the kept pairs (those that reach alpha)
    code: object  # each pair's pair_code (class ALPHA where kept)


def _alpha_sums(t: Types, fv, pairs: PairArrays, settings, c: Consts, n_pixels: int):
    """Pass 1's alpha statistic alone -> (acc, the pairs' Terms), scattered, not evaluated."""
    terms = pair_terms(t, gather_face(t, fv, pairs.bf), pairs.px, pairs.py, c, settings)
    acc = _alpha_target(t, n_pixels)
    _alpha_sum(t, acc, terms, coverage(t, terms, settings), pairs.pixel, settings)
    return acc, terms


def alpha(t: Types, fv, pairs: PairArrays, settings, c: Consts, n_pixels: int, n_faces: int):
    """Per-pixel alpha (B*H*W,) of every mode, AD recorded where fv has gradients on (the modes
    outside ``backward.supported_alpha``): one pass over the pairs, one small per-pixel kernel."""
    if dr.width(pairs.bf) == 0:
        return dr.zeros(t.Float, n_pixels)
    acc, _ = _alpha_sums(t, fv, pairs, settings, c, n_pixels)
    eval_with_pairs(pairs, acc)
    return _alpha_of(t, alpha_stat(t, acc, n_pixels), settings, opaque(t.Float, float(n_faces)))


def _alpha_phase(static, fv, cand: Candidates, c: Consts, dims: Dims):
    """The pairs, their alpha statistic, alpha (B*H*W,) and (``want_state``) the mask of kept pairs."""
    t, modes, small, n_pixels, want_state = static
    pairs = pairs_of(t, cand, c, dims, small)
    acc, terms = _alpha_sums(t, fv, pairs, modes, c, n_pixels)
    code = pair_code(t, terms, False)
    eval_with_pairs(pairs, acc, *([code] if want_state else []))
    out = _alpha_of(t, alpha_stat(t, acc, n_pixels), modes, dims.n_faces_f)
    if not want_state:
        dr.eval(out)
        return (out,)
    mask = code_class(code) == ALPHA
    dr.eval(out, mask)
    return out, pairs, acc, code, mask


def forward_alpha(t: Types, fv, settings, c: Consts, dims: Dims, n_bf: int, n_pixels: int, want_state: bool):
    """Alpha only, the modes of ``backward.supported_alpha`` without AD: (alpha (B*H*W,), i.e. the
    (B, 1, H, W) image, and an :class:`AlphaState` or None). Three frozen phases (boxes, row
    spans, the alpha pass), two readbacks and (with ``want_state``) a compress."""
    cand = find_pairs(t, fv, c, n_bf, cull=settings.dist_mode == "euclidean")
    if cand is None:
        return dr.zeros(t.Float, n_pixels), (AlphaState(None, None, None, None) if want_state else None)
    widths = (dr.width(cand.spans.cnt), dr.width(cand.span))
    out = run(_alpha_phase, (t, modes_of(settings), n_bf < 2**24, n_pixels, want_state), fv, cand, c, dims,
              widths=widths)  # fmt: skip
    if not want_state:
        return out[0], None
    image, pairs, acc, code, mask = out
    return image, AlphaState(pairs, acc, dr.compress(mask), code)


def zbuffer(t: Types, terms: Terms, pairs: PairArrays, n_pixels: int, extra=()):
    """Per pixel: depth of the hard winner (inf where none), its flat face id b*F+f (0xFFFFFFFF
    where none), and whether there is one. ``extra``: pending arrays evaluated with pass 1."""
    cand = terms.rgb_ok & terms.inside01
    zd = dr.detach(terms.zp)
    (zmin,) = _targets(t, n_pixels, 1, float("inf"))
    (fmin,) = _targets(t, n_pixels, 1, 0xFFFFFFFF, t.UInt32)
    dr.scatter_reduce(dr.ReduceOp.Min, zmin, zd, pairs.pixel, cand, mode=PIXEL_MODE)
    eval_with_pairs(pairs, zmin, *extra)
    at_min = cand & (zd == dr.gather(t.Float, zmin, pairs.pixel))
    dr.scatter_reduce(dr.ReduceOp.Min, fmin, pairs.bf, pairs.pixel, at_min, mode=PIXEL_MODE)
    dr.eval(fmin)
    zmin, fmin = crop(t, zmin, n_pixels), crop(t, fmin, n_pixels)
    has = fmin != 0xFFFFFFFF
    return zmin, fmin, has


def _winner_rgb(t: Types, tex, terms: Terms, pairs: PairArrays, zmin, fmin, has, settings, texels: int, c: Consts,
                n_pixels: int, extra=(), want_win: bool = False):  # fmt: skip
    """Hard RGB per pixel (n_pixels,) x 3: the winner's colour (:func:`zbuffer`'s zmin, fmin,
    has), the background where there is none; AD-attached where tex is -> (rgb, the pairs' winner
    mask). The pending arrays ``extra`` (and, with ``want_win``, the mask) are evaluated with the
    colours."""
    col = face_colour(t, tex, pairs.bf, terms.wn, settings, texels, c)
    win = _is_winner(t, terms, pairs, zmin, fmin)
    planes = _targets(t, n_pixels, 3)
    for ch in range(3):  # one winner per pixel: plain writes (no per-thread copies to merge)
        dr.scatter(planes[ch], col[ch], pairs.pixel, win)
    dr.eval(*planes, *extra, *((win,) if want_win else ()))
    return tuple(dr.select(has, crop(t, planes[ch], n_pixels), c.bg[ch]) for ch in range(3)), win


def _is_winner(t: Types, terms: Terms, pairs: PairArrays, zmin, fmin):
    cand = terms.rgb_ok & terms.inside01
    return cand & (pairs.bf == dr.gather(t.UInt32, fmin, pairs.pixel))
