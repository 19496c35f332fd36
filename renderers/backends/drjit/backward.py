"""A hand-written backward pass of the common modes, one kernel over the pixel-face pairs.

Covered (:func:`supported`): ``dist_mode="euclidean"``, ``alpha_mode`` "prod" or "sum",
``rgb_mode`` "softmax" or "hard", both texture types, either facing; for ``channels="alpha"``
(:func:`supported_alpha`, :func:`alpha_backward`) euclidean with prod or sum alpha, whatever the
RGB settings: the alpha-only pair kernel alone. Every other mode combination keeps Dr.Jit's
reverse-mode AD (``renderer._Forward``, ``renderer._AlphaForward``).

The forward pass (``passes.forward``, without AD) leaves per-pixel sums behind
(:class:`passes.PixelState`: L = -sum softplus or sum D, the softmax shift m, the denominator
S0 and the output rgb). From them and the output gradients, one small per-pixel kernel forms

    ka  = dA/dL-ish factor: gA * exp(L) (prod) or gA / F (sum)
    u_c = g_c / S0,   wv = sum_c g_c rgb_c / S0

and then a single pass over the pairs (softmax RGB) recomputes each pair's terms (the same
formulas as ``terms.pair_terms``, which follow ``renderers/backends/torch/terms.py``) and applies
the chain rule by hand:

    e = D exp((z~ - m)/gamma);  drgb_c/de = (col_c - rgb_c)/S0  ->  G = sum_c u_c col_c - wv
    g_D = G exp(.) ;  g_z~ = G e / gamma ;  g_col_c = u_c e
    g_a = ka softplus'(a) (prod) | ka D (1 - D) (sum)  +  g_D D (1 - D)
    a = +-d2/sigma (min over three clamped segment distances), z_p = 1 / sum_k w'_k / z_k,
    w' = clip(w, 0, 1) / max(sum, 1e-5), w = cross / clamp(area): torch's clamp/clip gradients
    (inclusive bounds), the minimum routes to the lowest-index nearest edge (the tie rule of
    ``renderers.constants``). Pass 1 records that edge and the inside test in each pair's code
    (``passes.pair_code``): only that edge's segment is recomputed here, bit for bit the forward's.

Hard RGB: the alpha pair kernel over every kept pair (``passes.PixelState.sel_alpha``), and one
over the winners (one pair per covered pixel): d rgb / d col = 1, so a winner adds the pixel's
rgb gradient g to its texel, or g w'_k to its corner colours and, through w', to its corners'
x and y (the winner and the texel are discrete choices).

The pair kernels leave each lane's gradients (9 corner, and 3 texel or 9 corner-colour ones);
they are summed into the face arrays in one of two ways (:func:`face_runs`):

- on CUDA in a fixed order (:func:`_sum_by_runs`): pairs are face-major, so a face's lanes are
  one run; one lane per face adds its run in lane order, in registers (and into its own texels).
  Two backward passes of one forward give the same bits, whatever the threads.
- on LLVM by scatter-adds (:func:`_sum_by_scatter`): the corner and corner-colour ones as
  packets of 4 into per-thread copies (``FACE_STRIDE``, ``arrays.face_mode``), the texel ones by
  one lane per face over its run of pairs (:func:`_texel_runs`); the threads' blocks set the
  order of a sum.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import drjit as dr

from ...constants import AREA_EPS, WSUM_EPS, ZINV_EPS
from ...registry import BackendSettingError
from . import passes as P
from . import terms as T
from .arrays import SCATTER_MODE, Consts, Dims, face_mode, padded
from .freeze import run
from .pairs import PairArrays, subset


def _face_runs_setting():
    value = os.environ.get("VMR_DRJIT_FACE_RUNS", "")
    if value not in ("", "0", "1"):
        raise BackendSettingError(f"VMR_DRJIT_FACE_RUNS={value!r}: expected 1 (fixed-order sums), 0 (scatter-adds) or unset")
    return None if value == "" else value == "1"


# How the backward sums each face's lanes: None by Dr.Jit backend (CUDA: :func:`_sum_by_runs`,
# in a fixed order; LLVM: :func:`_sum_by_scatter`, per-thread copies), True / False force
# either (``VMR_DRJIT_FACE_RUNS=1`` / ``0``; the tests run the CUDA layout on LLVM). Part of
# the frozen phases' keys.
FACE_RUNS = _face_runs_setting()


def runs_on(device_type: str) -> bool:
    """Whether the backward sums per face in lane order (:func:`_sum_by_runs`, deterministic) on
    a torch device type ("cpu": LLVM, "cuda": CUDA)."""
    return device_type != "cpu" if FACE_RUNS is None else bool(FACE_RUNS)


def face_runs(t) -> bool:
    """:func:`runs_on` for the Dr.Jit backend of the types ``t``."""
    return runs_on("cpu" if _is_llvm(t) else "cuda")


def supported(settings) -> bool:
    return (
        settings.dist_mode == "euclidean"
        and settings.alpha_mode in ("prod", "sum")
        and settings.rgb_mode in ("softmax", "hard")
    )


def supported_alpha(settings) -> bool:
    """The modes whose alpha-only backward (``channels="alpha"``) is hand-written."""
    return settings.dist_mode == "euclidean" and settings.alpha_mode in ("prod", "sum")


def alpha_factor(ga, acc, settings, n_faces_f):
    """Per pixel, dLoss/dL = gA exp(L) (prod; L = acc = -sum softplus) or dLoss/d(sum D) = gA / F
    (sum) from the alpha gradient gA. n_faces_f: F as an opaque Float."""
    return ga * dr.exp(acc) if settings.alpha_mode == "prod" else ga / n_faces_f


def pixel_factors(t, st, grads, settings, n_faces_f):
    """Per-pixel factors of the pair backward (one small kernel). n_faces_f: F as an opaque Float."""
    gr, gg, gb, ga = grads
    ka = alpha_factor(ga, st.acc, settings, n_faces_f)
    inv = 1.0 / st.s0
    u = (gr * inv, gg * inv, gb * inv)
    wv = (gr * st.rgb[0] + gg * st.rgb[1] + gb * st.rgb[2]) * inv
    dr.eval(ka, *u, wv)
    return ka, u, wv


def _backward_phase(static, fv, tex, pairs: PairArrays, code, sel_rgb, sel_alpha, acc, shift, s0, rgb, g, c: Consts,
                    dims: Dims):  # fmt: skip
    """The pair backward as a frozen phase (``freeze.run``): (grad of fv, grad of tex), each
    where asked for. g: the flat (B, 4, H, W) output gradient; sel_rgb / sel_alpha: None where
    no pair is in the set (or, for sel_alpha, where fv needs no gradient). The gradients are
    allocated here (memsets of the recorded sizes: the sizes are part of ``static``); targets
    passed in would be copied on every replay (Dr.Jit copies a scatter target that is also
    referenced elsewhere)."""
    t, modes, n_pixels, hw, texels, n_fv, n_tex, want_fv, want_tex, by_runs = static
    base = P.plane_index(t, dims, n_pixels, hw)
    grads = [dr.gather(t.Float, g, base + dims.planes[k - 1] if k else base) for k in range(4)]
    st = P.PixelState(pairs, P.alpha_stat(t, acc, n_pixels), shift, s0, rgb, sel_rgb, sel_alpha, code)
    hard = modes.rgb_mode == "hard"
    if hard:  # the winners' rgb gradients are the pixels' own
        ka = alpha_factor(grads[3], st.acc, modes, dims.n_faces_f)
        dr.eval(ka, *grads[:3])
    else:
        ka, u, wv = pixel_factors(t, st, grads, modes, dims.n_faces_f)
    alpha_lanes = rgb_lanes = None
    if sel_alpha is not None:
        alpha_lanes = _alpha_pairs(t, fv, subset(pairs, sel_alpha), dr.gather(t.UInt32, code, sel_alpha), ka, modes, c)
    if sel_rgb is not None and hard:
        rgb_lanes = _hard_rgb_pairs(t, fv, tex, subset(pairs, sel_rgb), grads[:3], modes, c, texels, want_fv, want_tex)
    elif sel_rgb is not None:
        rgb_lanes = _rgb_pairs(t, fv, tex, subset(pairs, sel_rgb), dr.gather(t.UInt32, code, sel_rgb), st, ka, u, wv,
                               modes, c, texels, want_fv, want_tex)  # fmt: skip
    total = _sum_by_runs if by_runs else _sum_by_scatter
    return total(t, pairs.bf, sel_rgb, rgb_lanes, sel_alpha, alpha_lanes, modes, n_fv, n_tex, want_fv, want_tex)


class _RgbLanes(NamedTuple):
    """What each lane (pair) of an RGB pair kernel adds to its face: ``fv`` its 9 corner
    gradients (an entry None: 0), or None where fv needs none or the mode gives none (hard RGB
    with a surface texture); ``col`` its 9 corner-colour gradients (vertex colours) or its texel's 3
    gradients, ``texel`` that texel's flat id (a surface texture); ``col`` None: tex needs none."""

    fv: tuple | None
    col: tuple | None
    texel: object


def _sum_by_scatter(t, bf, sel_rgb, rgb: _RgbLanes | None, sel_alpha, alpha: tuple | None, modes, n_fv: int,
                    n_tex: int, want_fv: bool, want_tex: bool):  # fmt: skip
    """The lanes' gradients scatter-added into the faces (``face_mode``) and the surface texels
    (on LLVM by :func:`_texel_runs`, else ``SCATTER_MODE``). alpha: the 9 per-lane gradients of
    the alpha-only lanes ``sel_alpha``. The sums' order follows the threads."""
    vertex = modes.texture_type == "vertex"
    texel_runs = want_tex and not vertex and _is_llvm(t)
    gfv = _nine_target(t, n_fv) if want_fv else None
    gtex = None
    if want_tex and not texel_runs:
        gtex = _nine_target(t, n_tex) if vertex else dr.zeros(t.Float, n_tex)
    dr.make_opaque(*[x for x in (gfv, gtex) if x is not None])
    if alpha is not None:
        _add_nine(t, gfv, dr.gather(t.UInt32, bf, sel_alpha), alpha)
        dr.eval(gfv)
    if rgb is not None:
        face = dr.gather(t.UInt32, bf, sel_rgb)
        if want_fv and rgb.fv is not None:
            _add_nine(t, gfv, face, rgb.fv)
        if texel_runs:
            gtex = _texel_runs(t, bf, sel_rgb, n_fv // 9, n_tex, rgb.texel, rgb.col)
        elif want_tex and vertex:
            _add_nine(t, gtex, face, rgb.col)
        elif want_tex:
            for ch in range(3):
                P.add(gtex, rgb.col[ch], rgb.texel * 3 + ch, True, SCATTER_MODE)
    elif texel_runs:
        gtex = dr.zeros(t.Float, n_tex)
    if gfv is not None:
        gfv = _nine_result(t, gfv, n_fv)
    if gtex is not None and vertex:
        gtex = _nine_result(t, gtex, n_tex)
    return tuple(x for x in (gfv, gtex) if x is not None)


def _sum_by_runs(t, bf, sel_rgb, rgb: _RgbLanes | None, sel_alpha, alpha: tuple | None, modes, n_fv: int,
                 n_tex: int, want_fv: bool, want_tex: bool):  # fmt: skip
    """The lanes' gradients summed per face in lane order: one lane per face loops over its run
    of RGB lanes (:func:`_runs`), then over its run of alpha-only lanes, adding in registers and
    into its own texels (uncontended). Every sum has one fixed order whatever the threads, so two
    backward passes of one forward give the same bits."""
    n_bf = n_fv // 9
    vertex = modes.texture_type == "vertex"
    zero = dr.zeros(t.Float, n_bf)
    dr.make_opaque(zero)
    sums, packed = [zero] * 18, None  # per face: its 9 corner gradients, then its 9 corner colours'
    if want_tex and not vertex:
        packed = _texel_packets(t, n_tex)
    if rgb is not None:
        lanes = dict(enumerate(rgb.fv)) if want_fv and rgb.fv is not None else {}
        if want_tex and vertex:
            lanes.update(enumerate(rgb.col, start=9))
        texel = (rgb.texel, rgb.col) if packed is not None else None
        if lanes or texel:
            _add_runs(t, bf, sel_rgb, sums, lanes, texel, packed)
            dr.eval(*sums)  # the loop's sums with its texel scatters: one kernel
    if alpha is not None:
        _add_runs(t, bf, sel_alpha, sums, dict(enumerate(alpha)))
    sums_fv, sums_col = sums[:9], sums[9:]
    out = []
    if want_fv:
        out.append(_interleave(t, sums_fv, n_fv))
    if want_tex:
        out.append(_interleave(t, sums_col, n_tex) if vertex else _unpack_texels(t, packed, n_tex))
    return tuple(out)


def _is_llvm(t) -> bool:
    return dr.backend_v(t.Float) == dr.JitBackend.LLVM


def _runs(t, bf, sel, n_bf: int, lanes):
    """(start, end), (n_bf,) UInt32 each: face f's lanes are start[f] .. end[f] - 1 (a face
    without lanes: 0 .. 0). Lane i is pair sel[i] of face bf[sel[i]]: non-decreasing (pairs are
    face-major and a selection keeps their order). The per-lane arrays ``lanes`` that the runs
    read are evaluated here, in one kernel with the pair kernel whose scatters are pending
    (gathers from the evaluated bf and sel only: a gather from an unevaluated array would run
    the pending scatters in a kernel of their own)."""
    U = t.UInt32
    i = dr.arange(U, dr.width(sel))
    face = dr.gather(U, bf, sel)
    prev = dr.gather(U, bf, dr.gather(U, sel, dr.maximum(i, 1) - 1))
    start, end = dr.zeros(U, n_bf), dr.zeros(U, n_bf)
    dr.make_opaque(start, end)
    dr.scatter(start, i, face, (i == 0) | (prev != face))
    dr.scatter_reduce(dr.ReduceOp.Max, end, i + 1, face, mode=SCATTER_MODE)  # integer max: any order, one result
    dr.eval(start, end, *lanes)
    return start, end


def _add_runs(t, bf, sel, sums, lanes: dict, texel=None, packed=None):
    """sums[k] += each face's sum of lanes[k] over its run of the lanes ``sel`` (in place; a None
    lane adds nothing), by :func:`_run_sums` (``texel``, ``packed``: its texel scatters)."""
    slots = [k for k, v in lanes.items() if v is not None]
    values = [lanes[k] for k in slots]
    runs = _runs(t, bf, sel, dr.width(sums[0]), values + ([texel[0], *texel[1]] if texel else []))
    for k, v in zip(slots, _run_sums(t, runs, [sums[k] for k in slots], values, texel, packed)):
        sums[k] = v


def _run_sums(t, runs, init, values, texel=None, packed=None):
    """Per face (one lane each), init[j] + the sum of values[j] over its run of lanes
    (:func:`_runs`), added in lane order. With ``texel`` = (flat texel ids, 3 gradients) per lane,
    also each lane's 3 gradients added into its texel's packet in ``packed``
    (:func:`_texel_packets`), in lane order too: no two faces, and so no two threads, share a
    texel (on LLVM packets with ``NoConflicts``, elsewhere uncontended atomics)."""
    F, U = t.Float, t.UInt32
    mode = dr.ReduceMode.NoConflicts if _is_llvm(t) else dr.ReduceMode.Direct

    def body(k, e, *acc):
        if texel is not None:
            ids, gcol = texel
            value = t.Array4(dr.gather(F, gcol[0], k), dr.gather(F, gcol[1], k), dr.gather(F, gcol[2], k), 0.0)
            dr.scatter_add(packed, value, dr.gather(U, ids, k), mode=mode)
        return (k + 1, e, *[a + dr.gather(F, x, k) for a, x in zip(acc, values)])

    return list(dr.while_loop((*runs, *init), lambda k, e, *acc: k < e, body)[2:])


def _texel_runs(t, bf, sel, n_bf: int, n_tex: int, texel, gcol):
    """Surface-texel gradients (n_tex,) = (B*F*T*3,) on LLVM from the RGB pair kernel's lanes:
    lane i (pair ``sel[i]``) adds gcol (3 Floats) to texel ``texel[i]`` (a flat texel id): one
    lane per face adds its run's gradients into its own texels (:func:`_run_sums`). (A packet
    scatter-add is one vector read-modify-write per lane; atomics with ``Local`` loop over a SIMD
    packet's distinct texels, about one per pair, with a horizontal sum and an atomic each.)"""
    packed = _texel_packets(t, n_tex)
    _run_sums(t, _runs(t, bf, sel, n_bf, [texel, *gcol]), [], [], (texel, gcol), packed)
    return _unpack_texels(t, packed, n_tex)


def _texel_packets(t, n_tex: int):
    """Zeros for surface-texel gradients (n_tex,) = (B*F*T*3,) as packets of 4: texel k's at
    4k .. 4k + 2 (see :func:`_unpack_texels`)."""
    packed = dr.zeros(t.Float, n_tex // 3 * 4)
    dr.make_opaque(packed)
    return packed


def _unpack_texels(t, packed, n_tex: int):
    """The (n_tex,) texel gradients from their :func:`_texel_packets`: one compacting kernel."""
    F = t.Float
    gtex = dr.empty(F, n_tex)  # every entry written below
    j = dr.arange(t.UInt32, n_tex // 3)
    for ch in range(3):  # disjoint writes: NoConflicts keeps the three in one kernel
        dr.scatter(gtex, dr.gather(F, packed, j * 4 + ch), j * 3 + ch, mode=dr.ReduceMode.NoConflicts)
    return gtex


def _interleave(t, cols, n: int):
    """(n,) with entry 9 f + k = cols[k][f] (9 per-face arrays): one kernel of disjoint writes."""
    out = dr.empty(t.Float, n)  # every entry written below
    j = dr.arange(t.UInt32, n // 9)
    for k in range(9):  # disjoint writes: NoConflicts keeps the nine in one kernel
        dr.scatter(out, cols[k], j * 9 + k, mode=dr.ReduceMode.NoConflicts)
    return out


def pair_backward(t, fv, tex, st: P.PixelState, g, settings, c: Consts, dims: Dims, n_pixels: int,
                  texels: int, want_fv: bool, want_tex: bool):  # fmt: skip
    """(grad of fv (B*F*9,) or None, grad of tex or None) as flat Dr.Jit arrays, from the
    forward's :class:`passes.PixelState` and g, the flat (B, 4, H, W) output gradient.

    Two pair kernels: the pairs that reach RGB (``st.sel_rgb``: the full chain) and those kept
    for alpha only (``st.sel_alpha``: coverage only, no depth / colour / barycentric terms). The
    forward pass's classification is reused as is (no test is repeated here)."""
    F = t.Float
    if st.pairs is None:
        return (dr.zeros(F, dr.width(fv)) if want_fv else None), (dr.zeros(F, dr.width(tex)) if want_tex else None)
    n_rgb, n_alpha = dr.width(st.sel_rgb), (dr.width(st.sel_alpha) if want_fv else 0)
    sel_rgb = st.sel_rgb if n_rgb else None
    sel_alpha = st.sel_alpha if n_alpha else None
    widths = (dr.width(st.pairs.bf),) + ((n_rgb,) if n_rgb else ()) + ((n_alpha,) if n_alpha else ())
    hw = settings.height * settings.width
    static = (t, P.modes_of(settings), n_pixels, hw, texels, dr.width(fv), dr.width(tex), want_fv, want_tex,
              face_runs(t))  # fmt: skip
    out = list(run(_backward_phase, static, fv, tex, st.pairs, st.code, sel_rgb, sel_alpha, st.acc, st.shift, st.s0,
                   st.rgb, g, c, dims, widths=widths))  # fmt: skip
    return (out.pop(0) if want_fv else None), (out.pop(0) if want_tex else None)


def _alpha_backward_phase(static, fv, pairs: PairArrays, code, sel, acc, g, c: Consts, dims: Dims):
    """The alpha-only backward as a frozen phase: (grad of fv,) from g, the flat (B, 1, H, W)
    alpha gradient, over the kept pairs ``sel``: coverage terms only (``_alpha_pairs``)."""
    t, modes, n_pixels, n_fv, by_runs = static
    ka = alpha_factor(g, P.alpha_stat(t, acc, n_pixels), modes, dims.n_faces_f)
    dr.eval(ka)
    lanes = _alpha_pairs(t, fv, subset(pairs, sel), dr.gather(t.UInt32, code, sel), ka, modes, c)
    total = _sum_by_runs if by_runs else _sum_by_scatter
    return total(t, pairs.bf, None, None, sel, lanes, modes, n_fv, 0, True, False)


def alpha_backward(t, fv, st: P.AlphaState, g, settings, c: Consts, dims: Dims, n_pixels: int):
    """grad of fv (B*F*9,) as a flat Dr.Jit array for ``channels="alpha"``, from the forward's
    :class:`passes.AlphaState` and g, the flat (B, 1, H, W) alpha gradient: one pair kernel."""
    if st.pairs is None or dr.width(st.sel) == 0:
        return dr.zeros(t.Float, dr.width(fv))
    widths = (dr.width(st.pairs.bf), dr.width(st.sel))
    static = (t, P.modes_of(settings), n_pixels, dr.width(fv), face_runs(t))
    (gfv,) = run(_alpha_backward_phase, static, fv, st.pairs, st.code, st.sel, st.acc, g, c, dims, widths=widths)
    return gfv


# Per-face gradients of 9 values (the corners' x, y, z; the corner colours): on LLVM face f's
# accumulate at FACE_STRIDE f .. FACE_STRIDE f + 8 as up to three packets of 4 per lane
# (``ReduceMode.Expand``: one vector read-modify-write per lane each, see passes.packet_entry),
# then :func:`_nine_result` compacts them to 9 f .. 9 f + 8; elsewhere they are scattered at
# stride 9 with ``arrays.face_mode``.
FACE_STRIDE = 12


def _nine_target(t, n: int):
    """Zeros for a per-face gradient of n = 9 B*F entries (see FACE_STRIDE). On LLVM padded to a
    power of 2 (Expand bakes the target size into the kernel: a size class, so that a new batch
    size mostly reuses the kernels; every thread gets a copy of the padded size)."""
    if face_mode(t) == dr.ReduceMode.Expand:
        return dr.zeros(t.Float, padded(n // 9 * FACE_STRIDE))
    return dr.zeros(t.Float, n)


def _add_nine(t, target, face, g):
    """Scatter-add g (9 per-lane values of face ``face``; None: 0) into a :func:`_nine_target`."""
    mode = face_mode(t)
    if mode != dr.ReduceMode.Expand:
        for k in range(9):
            if g[k] is not None:
                P.add(target, g[k], face * 9 + k, True, mode)
        return
    g = list(g) + [None] * (FACE_STRIDE - 9)
    for k in range(0, 9, 4):
        if any(v is not None for v in g[k : k + 4]):
            packet = t.Array4(*[0.0 if v is None else v for v in g[k : k + 4]])
            dr.scatter_add(target, packet, face * (FACE_STRIDE // 4) + k // 4, mode=mode)


def _nine_result(t, target, n: int):
    """The (n,) gradient accumulated in a :func:`_nine_target` (on LLVM one compacting kernel)."""
    if face_mode(t) != dr.ReduceMode.Expand:
        return target
    j = dr.arange(t.UInt32, n // 9)
    return _interleave(t, [dr.gather(t.Float, target, j * FACE_STRIDE + k) for k in range(9)], n)


def _corners(t, fv, base):
    return [[dr.gather(t.Float, fv, base + (3 * k + j)) for j in range(3)] for k in range(3)]


def _coverage(t, xs, ys, code, px, py):
    """d2 and its backward from the one segment that gives it: the edge k of the pair's code
    (pass 1's ``terms.nearest_edge``, the first smallest of the three), from corner k to corner
    k + 1; the same formula on the same corners, so d2 is the forward's bit for bit. xs, ys: the
    corners' x and y (3 each) -> (d2, d2_bwd); ``d2_bwd(g)`` = (gx0, gy0, gx1, gy1, gx2, gy2)."""
    k = P.code_edge(code)
    k1 = dr.select(k == 2, t.UInt32(0), k + 1)
    d2, bwd = T.segment(T.corner(k, *xs), T.corner(k, *ys), T.corner(k1, *xs), T.corner(k1, *ys), px, py)

    def d2_bwd(g_d2):
        gax, gay, gbx, gby = bwd(g_d2)
        # corner j gets the first end's gradient of edge j and the second end's of edge j - 1
        return tuple(dr.select(k == j, ga, 0.0) + dr.select(k1 == j, gb, 0.0)
                     for j in range(3) for ga, gb in ((gax, gbx), (gay, gby)))  # fmt: skip

    return d2, d2_bwd


def _alpha_pairs(t, fv, p: PairArrays, code, ka, settings, c):
    """Pairs kept for alpha only (``code``: their pair codes): g_a = ka softplus'(a) (prod) |
    ka D (1 - D) (sum) through a = +-d2/sigma -> each lane's 9 corner gradients (None: 0)."""
    base = p.bf * 9
    (x0, y0, _), (x1, y1, _), (x2, y2, _) = _corners(t, fv, base)
    d2, d2_bwd = _coverage(t, (x0, x1, x2), (y0, y1, y2), code, p.px, p.py)
    inside = P.code_inside(code)
    a = dr.select(inside, d2, -d2) / c.sigma
    dd = 1.0 / (1.0 + dr.exp(-a))
    g_a = dr.gather(t.Float, ka, p.pixel) * (T.softplus_slope(a, dd) if settings.alpha_mode == "prod" else dd * (1.0 - dd))
    gx0, gy0, gx1, gy1, gx2, gy2 = d2_bwd(dr.select(inside, g_a, -g_a) / c.sigma)
    return gx0, gy0, None, gx1, gy1, None, gx2, gy2, None


class _Bary(NamedTuple):
    """A pair's normalised barycentrics w' = clip(w, 0, 1) / max(sum, WSUM_EPS), w = cross /
    area_c (``terms.barycentrics``), with what their backward needs."""

    area: object  # twice the signed area, unclamped
    inv_area: object  # 1 / area_c
    w: tuple  # the raw barycentrics
    wsum_raw: object
    inv_s: object  # 1 / max(sum of the clipped w, WSUM_EPS)
    wn: tuple  # w'


def _bary(xs, ys, px, py) -> _Bary:
    (x0, x1, x2), (y0, y1, y2) = xs, ys
    area, area_c, w = T.barycentrics(x0, y0, x1, y1, x2, y2, px, py)
    wc = [dr.clip(w[k], 0.0, 1.0) for k in range(3)]
    wsum_raw = wc[0] + wc[1] + wc[2]
    wsum = dr.maximum(wsum_raw, WSUM_EPS)
    return _Bary(area, 1.0 / area_c, w, wsum_raw, 1.0 / wsum, (wc[0] / wsum, wc[1] / wsum, wc[2] / wsum))


def _bary_backward(b: _Bary, g_wn, xs, ys, px, py):
    """dLoss/d(x0, y0, x1, y1, x2, y2) from dLoss/dw' = g_wn (3) through w' = clip(w) / max(sum,
    eps) (clip passes on [0, 1], no gradient through the floor) and w = cross / area_c (no
    gradient through the area's clamp)."""
    (x0, x1, x2), (y0, y1, y2) = xs, ys
    wn, w, inv_s, inv_area = b.wn, b.w, b.inv_s, b.inv_area
    corr = dr.select(b.wsum_raw >= WSUM_EPS, (g_wn[0] * wn[0] + g_wn[1] * wn[1] + g_wn[2] * wn[2]) * inv_s, 0.0)
    g_w = [dr.select((w[k] >= 0.0) & (w[k] <= 1.0), g_wn[k] * inv_s - corr, 0.0) for k in range(3)]
    gc = [g_w[k] * inv_area for k in range(3)]
    g_area = dr.select((b.area >= AREA_EPS) | (b.area <= -AREA_EPS),
                       -(g_w[0] * w[0] + g_w[1] * w[1] + g_w[2] * w[2]) * inv_area, 0.0)  # fmt: skip
    # area = (x1-x0)(y2-y0) - (x2-x0)(y1-y0)
    gx0, gy0 = g_area * (y1 - y2), g_area * (x2 - x1)
    gx1, gy1 = g_area * (y2 - y0), g_area * (x0 - x2)
    gx2, gy2 = g_area * (y0 - y1), g_area * (x1 - x0)
    # cross_0 = (x1-p)(y2-q) - (x2-p)(y1-q)
    gx1 += gc[0] * (y2 - py)
    gy2 += gc[0] * (x1 - px)
    gx2 -= gc[0] * (y1 - py)
    gy1 -= gc[0] * (x2 - px)
    # cross_1 = (x2-p)(y0-q) - (x0-p)(y2-q)
    gx2 += gc[1] * (y0 - py)
    gy0 += gc[1] * (x2 - px)
    gx0 -= gc[1] * (y2 - py)
    gy2 -= gc[1] * (x0 - px)
    # cross_2 = (x0-p)(y1-q) - (x1-p)(y0-q)
    gx0 += gc[2] * (y1 - py)
    gy1 += gc[2] * (x0 - px)
    gx1 -= gc[2] * (y0 - py)
    gy0 -= gc[2] * (x1 - px)
    return gx0, gy0, gx1, gy1, gx2, gy2


def _corner_colours(t, tex, base):
    """cols[k][ch]: corner k's colour channel ch of each lane's face (vertex colours)."""
    return [[dr.gather(t.Float, tex, base + (3 * k + ch)) for ch in range(3)] for k in range(3)]


def _colour_lanes(t, tex, bf, base, wn, settings, c, texels):
    """Each lane's colour (3) at w' = wn -> (col, cols, texel): vertex colours: cols[k][ch] the
    face's corner colours, texel None; a surface texture: cols None, texel the flat id of the
    texel w' falls in (``terms.texel_of``, the forward's choice)."""
    if settings.texture_type == "vertex":
        cols = _corner_colours(t, tex, base)
        col = [wn[0] * cols[0][ch] + wn[1] * cols[1][ch] + wn[2] * cols[2][ch] for ch in range(3)]
        texel = None
    else:
        cols = None
        texel = T.texel_of(t, bf, wn, texels, c)
        col = [dr.gather(t.Float, tex, texel * 3 + ch) for ch in range(3)]
    return col, cols, texel


def _rgb_pairs(t, fv, tex, p: PairArrays, code, st, ka, u, wv, settings, c, texels, want_fv: bool, want_tex: bool):
    """Pairs that reach RGB in softmax mode (``code``: their pair codes): alpha and the softmax
    through coverage, depth and colour -> each lane's gradients (:class:`_RgbLanes`), those of fv
    and tex where asked for."""
    F = t.Float
    bf, pixel, px, py = p.bf, p.pixel, p.px, p.py
    base = bf * 9
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = _corners(t, fv, base)
    xs, ys = (x0, x1, x2), (y0, y1, y2)
    b = _bary(xs, ys, px, py)
    wn = b.wn
    d2, d2_bwd = _coverage(t, xs, ys, code, px, py)
    inside = P.code_inside(code)
    a = dr.select(inside, d2, -d2) / c.sigma
    zi = (1.0 / z0, 1.0 / z1, 1.0 / z2)
    inv = wn[0] / z0 + wn[1] / z1 + wn[2] / z2
    zp = 1.0 / dr.maximum(inv, ZINV_EPS)
    dd = 1.0 / (1.0 + dr.exp(-a))
    dd1 = dd * (1.0 - dd)

    # alpha
    g_a = dr.gather(F, ka, pixel) * (T.softplus_slope(a, dd) if settings.alpha_mode == "prod" else dd1)
    # softmax RGB
    zt = (c.far - zp) / c.depth_range
    ex = dr.exp((zt - dr.gather(F, st.shift, pixel)) / c.gamma)
    e = dd * ex
    col, cols, texel = _colour_lanes(t, tex, bf, base, wn, settings, c, texels)
    uu = [dr.gather(F, u[ch], pixel) for ch in range(3)]
    big_g = uu[0] * col[0] + uu[1] * col[1] + uu[2] * col[2] - dr.gather(F, wv, pixel)
    g_a = g_a + big_g * ex * dd1
    g_zp = -big_g * e / (c.gamma * c.depth_range)
    gcol = [uu[ch] * e for ch in range(3)]
    g_col = _colour_gradients(gcol, wn, cols) if want_tex else None
    if not want_fv:
        return _RgbLanes(None, g_col, texel)

    # coverage: a = +-d2 / sigma
    g = list(d2_bwd(dr.select(inside, g_a, -g_a) / c.sigma))
    # depth: zp = 1 / max(sum wn_k / z_k, ZINV_EPS), no gradient through the floor
    g_inv = dr.select(inv >= ZINV_EPS, -g_zp * zp * zp, 0.0)
    g_wn = [g_inv * zi[k] for k in range(3)]
    gz = [-g_inv * wn[k] * zi[k] * zi[k] for k in range(3)]
    if cols is not None:
        g_wn = [x + y for x, y in zip(g_wn, _wn_gradients(gcol, cols))]
    g = [x + y for x, y in zip(g, _bary_backward(b, g_wn, xs, ys, px, py))]
    return _RgbLanes((g[0], g[1], gz[0], g[2], g[3], gz[1], g[4], g[5], gz[2]), g_col, texel)


def _hard_rgb_pairs(t, fv, tex, p: PairArrays, grads, settings, c, texels, want_fv: bool, want_tex: bool):
    """The hard-RGB winners (one pair per covered pixel): rgb = the winner's colour, so
    dLoss/dcol = the pixel's rgb gradient ``grads`` (3 per-pixel arrays) -> each lane's
    gradients (:class:`_RgbLanes`): the texel's or the corner colours', and for vertex colours
    the corners' x, y through w' (the winner and the texel are discrete choices: no other
    gradient). ``fv`` None where there is none."""
    bf, pixel, px, py = p.bf, p.pixel, p.px, p.py
    base = bf * 9
    (x0, y0, _), (x1, y1, _), (x2, y2, _) = _corners(t, fv, base)
    xs, ys = (x0, x1, x2), (y0, y1, y2)
    b = _bary(xs, ys, px, py)
    _, cols, texel = _colour_lanes(t, tex, bf, base, b.wn, settings, c, texels)
    gcol = [dr.gather(t.Float, grads[ch], pixel) for ch in range(3)]
    g_col = _colour_gradients(gcol, b.wn, cols) if want_tex else None
    if not want_fv or cols is None:
        return _RgbLanes(None, g_col, texel)
    g = _bary_backward(b, _wn_gradients(gcol, cols), xs, ys, px, py)
    return _RgbLanes((g[0], g[1], None, g[2], g[3], None, g[4], g[5], None), g_col, texel)


def _wn_gradients(gcol, cols):
    """dLoss/dw' (3) through col = sum_k w'_k cols[k] (vertex colours) from dLoss/dcol = gcol."""
    return [gcol[0] * cols[k][0] + gcol[1] * cols[k][1] + gcol[2] * cols[k][2] for k in range(3)]


def _colour_gradients(gcol, wn, cols):
    """A lane's colour gradients from dLoss/dcol = gcol (3): the 9 corner colours' w'_k gcol_ch
    (vertex colours, ``cols`` not None) or the texel's 3 (gcol itself)."""
    if cols is None:
        return tuple(gcol)
    return tuple(gcol[ch] * wn[k] for k in range(3) for ch in range(3))
