"""The spec's per pixel-face terms and per-pixel reductions, written with Dr.Jit arrays.

Every function here works on flat Dr.Jit arrays of one module (``drjit.llvm.ad`` for CPU
tensors, ``drjit.cuda.ad`` for CUDA ones) and follows ``renderers/backends/torch/terms.py`` term
by term. Work is organised around explicit pixel-face *pairs*:

1. candidates: every (face, pixel of the face's conservative pixel box, as
   ``binning.face_pixel_ranges``) is one lane, expanded in Dr.Jit (prefix sums, no torch ops);
   the exact grown-box test (``binning.in_grown_box``) is applied per lane and
   :func:`drjit.compress` keeps the survivors. Pairs of one face are contiguous, so the
   backward pass's scatter-adds into the face arrays reduce within SIMD packets;
2. per pair: barycentrics, coverage, depth, facing, colour (plain vectorized arithmetic, so
   Dr.Jit's AD gives exact derivatives without any loop);
3. per pixel: sums by ``scatter_add`` (softplus sum for alpha, the two softmax sums), maxima
   and minima by ``scatter_reduce`` without gradients (softmax shift, z-buffer winner).

All scalars that change between calls (sigma, gamma, image size, ...) enter as opaque values,
so a new value never compiles a new kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

AREA_EPS = 1e-10  # |2-D signed area| floor for the barycentrics (spec step 2), as in terms.py
WSUM_EPS = 1e-5  # floor of the clipped barycentric sum (spec step 5), as in terms.py


# Per-pixel sums: atomics with in-packet pre-reduction. (The LLVM default for small targets,
# ReduceMode.Expand, evaluates every scatter in a kernel of its own.)
SCATTER_MODE = dr.ReduceMode.Local
# Per-pixel targets of the forward passes: one private copy of the target per thread, merged
# afterwards (no atomics; pairs of one face hit distinct pixels, so Local has nothing to reduce).
PIXEL_MODE = dr.ReduceMode.Expand


@dataclass
class Types:
    """The Dr.Jit array types of one backend and precision."""

    Float: type
    UInt32: type
    Int32: type
    Bool: type


def types_for(device_type: str, float64: bool) -> Types:
    if device_type == "cuda":
        import drjit.cuda.ad as m
    else:
        import drjit.llvm.ad as m
    return Types(m.Float64 if float64 else m.Float, m.UInt32, m.Int32, m.Bool)


@dataclass
class Consts:
    """Opaque per-call scalars (one evaluated value each, never a kernel literal)."""

    sigma: object
    gamma: object
    thr: object
    grow: object
    near: object
    far: object
    depth_range: object
    bg_eps: object
    bg: tuple
    width: object  # Float (for pixel centres)
    height: object
    scale: object
    width_u: object  # UInt32 (for pixel indices)
    texels: object  # R as Float (surface textures)


def make_consts(t: Types, settings, texels: int) -> Consts:
    F, U = t.Float, t.UInt32

    def o(v):
        return dr.opaque(F, float(v))

    return Consts(
        sigma=o(settings.sigma),
        gamma=o(settings.gamma),
        thr=o(settings.threshold),
        grow=o(settings.sqrt_threshold),
        near=o(settings.near),
        far=o(settings.far),
        depth_range=o(settings.far - settings.near),
        bg_eps=o(settings.bg_eps),
        bg=tuple(o(c) for c in settings.background),
        width=o(settings.width),
        height=o(settings.height),
        scale=o(settings.scale),
        width_u=dr.opaque(U, settings.width),
        texels=o(texels),
    )


def _div_small(I, F, a, b, b_float):
    """a // b for Int32 arrays 0 <= a < 2^24, b >= 1 (b_float = b as Float) without integer
    division (which LLVM scalarizes on x86): a float estimate, off by at most one, corrected."""
    q = I(dr.floor((F(a) + 0.5) / b_float))
    q = dr.select(q * b > a, q - 1, q)
    return dr.select((q + 1) * b <= a, q + 1, q)


def face_box_pairs(t: Types, fv, c: Consts, n_bf: int, n_faces: int, height: int, width: int):
    """Pixel-face pairs passing the exact grown-box test, expanded per face in Dr.Jit (no tiles).

    fv: flat (B*F*9,) detached face vertices. Each valid face (all z > 0) gets one lane per pixel
    of its conservative pixel box (floor / ceil of the grown box edges, clamped to the image, as
    ``binning.face_pixel_ranges``); the exact test ``binning.in_grown_box`` is applied per lane
    and the survivors kept. Pairs come out face-major: (b, f, r, c) order, one face contiguous.
    Returns :class:`Pairs`, or None when no pair survives.
    """
    F, U, I = t.Float, t.UInt32, t.Int32
    bf = dr.arange(U, n_bf)
    v = gather_face(t, fv, bf)
    xs, ys, zs = [v[k][0] for k in range(3)], [v[k][1] for k in range(3)], [v[k][2] for k in range(3)]
    xmin = dr.minimum(dr.minimum(xs[0], xs[1]), xs[2])
    xmax = dr.maximum(dr.maximum(xs[0], xs[1]), xs[2])
    ymin = dr.minimum(dr.minimum(ys[0], ys[1]), ys[2])
    ymax = dr.maximum(dr.maximum(ys[0], ys[1]), ys[2])
    valid = (zs[0] > 0) & (zs[1] > 0) & (zs[2] > 0)
    xlo, xhi, ylo, yhi = xmin - c.grow, xmax + c.grow, ymin - c.grow, ymax + c.grow
    # column c has centre x = (2c + 1 - W)/s  <=>  c = (x s + W - 1)/2 ; row r: r = (H - 1 - y s)/2
    wm1, hm1 = c.width - 1.0, c.height - 1.0
    c0 = I(dr.clip(dr.floor((xlo * c.scale + wm1) * 0.5), 0.0, c.width))
    c1 = I(dr.clip(dr.ceil((xhi * c.scale + wm1) * 0.5), -1.0, wm1))
    r0 = I(dr.clip(dr.floor((hm1 - yhi * c.scale) * 0.5), 0.0, c.height))
    r1 = I(dr.clip(dr.ceil((hm1 - ylo * c.scale) * 0.5), -1.0, hm1))
    ncol, nrow = c1 - c0 + 1, r1 - r0 + 1
    nonempty = valid & (ncol > 0) & (nrow > 0)
    count = U(dr.select(nonempty, ncol * nrow, 0))
    ncol_f = F(ncol)
    dr.eval(count, c0, r0, ncol, ncol_f, xlo, xhi, ylo, yhi)
    nz = dr.compress(count > 0)
    if dr.width(nz) == 0:
        return None
    cnt = dr.gather(U, count, nz)
    offs = dr.prefix_sum(cnt)
    dr.eval(offs)
    total = int(offs[dr.width(offs) - 1] + cnt[dr.width(cnt) - 1])
    if total == 0:
        return None
    marks = dr.zeros(U, total)
    dr.scatter(marks, U(1), offs)
    rank1 = dr.prefix_reduce(dr.ReduceOp.Add, marks, exclusive=False)  # 1 + rank of the lane's face in nz
    dr.eval(rank1)
    wu = c.width_u

    def lanes(lane, rank1_l):
        rank_l = rank1_l - 1
        face = dr.gather(U, nz, rank_l)
        local = I(lane - dr.gather(U, offs, rank_l))
        # local // ncol without integer division (scalarized on the CPU): a float estimate, corrected
        nc = dr.maximum(dr.gather(I, ncol, face), 1)  # >= 1 (tail lanes of a packet gather 0)
        q = _div_small(I, F, local, nc, dr.gather(F, ncol_f, face))
        row = dr.gather(I, r0, face) + q
        col = dr.gather(I, c0, face) + (local - q * nc)
        return face, row, col

    lane = dr.arange(U, total)
    face, row, col = lanes(lane, rank1)
    px, py = pixel_centre(t, row, col, c)
    keep = (
        (px >= dr.gather(F, xlo, face)) & (px <= dr.gather(F, xhi, face))
        & (py >= dr.gather(F, ylo, face)) & (py <= dr.gather(F, yhi, face))
    )
    kept = dr.compress(keep)
    if dr.width(kept) == 0:
        return None
    face, row, col = lanes(kept, dr.gather(U, rank1, kept))
    px, py = pixel_centre(t, row, col, c)
    if n_bf < 2**24:
        batch = U(_div_small(I, F, I(face), dr.opaque(I, n_faces), dr.opaque(F, float(n_faces))))
    else:
        batch = face // dr.opaque(U, n_faces)
    pixel = (batch * dr.opaque(U, height) + U(row)) * wu + U(col)
    dr.eval(face, pixel, px, py)
    return Pairs(face, pixel, px, py)


def pixel_centre(t: Types, row, col, c: Consts):
    """px = (2c + 1 - W) / s, py = (H - 1 - 2r) / s, as binning.pixel_x / pixel_y (exact integers first)."""
    px = (t.Float(t.Int32(col) * 2 + 1) - c.width) / c.scale
    py = (c.height - t.Float(t.Int32(row) * 2 + 1)) / c.scale
    return px, py


@dataclass
class Pairs:
    """Per pixel-face pair index arrays."""

    bf: object  # UInt32 flat face id b*F + f
    pixel: object  # UInt32 flat pixel id (b*H + r)*W + c
    px: object
    py: object


@dataclass
class Terms:
    """Per pair quantities of terms.PairTerms, plus what the reductions need."""

    a: object  # sigmoid argument (0 where not kept, so that no inf/NaN reaches AD)
    keep: object
    inside01: object
    zp: object
    wn: tuple
    rgb_ok: object


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _segment_d2(ax, ay, bx, by, px, py):
    ex, ey = bx - ax, by - ay
    l2 = ex * ex + ey * ey
    nonzero = l2 > 0
    tt = ((px - ax) * ex + (py - ay) * ey) / dr.select(nonzero, l2, 1.0)
    tt = dr.clip(dr.select(nonzero, tt, 0.0), 0.0, 1.0)
    dx, dy = px - (ax + tt * ex), py - (ay + tt * ey)
    return dx * dx + dy * dy


def gather_face(t: Types, fv, bf):
    """The 9 coordinates of each pair's face from flat fv (B*F*9,), AD-attached: [[x,y,z] x 3]."""
    base = bf * 9
    return [[dr.gather(t.Float, fv, base + (3 * k + j), mode=SCATTER_MODE) for j in range(3)] for k in range(3)]


def pair_terms(t: Types, v, px, py, c: Consts, settings) -> Terms:
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = v
    area = _cross(x1 - x0, y1 - y0, x2 - x0, y2 - y0)
    area_c = dr.select(area >= 0, dr.maximum(area, AREA_EPS), dr.minimum(area, -AREA_EPS))
    w0 = _cross(x1 - px, y1 - py, x2 - px, y2 - py) / area_c
    w1 = _cross(x2 - px, y2 - py, x0 - px, y0 - py) / area_c
    w2 = _cross(x0 - px, y0 - py, x1 - px, y1 - py) / area_c
    inside01 = (w0 >= 0) & (w0 <= 1) & (w1 >= 0) & (w1 <= 1) & (w2 >= 0) & (w2 <= 1)
    mode = settings.dist_mode
    if mode == "euclidean":
        d2 = dr.minimum(
            dr.minimum(_segment_d2(x0, y0, x1, y1, px, py), _segment_d2(x1, y1, x2, y2, px, py)),
            _segment_d2(x2, y2, x0, y0, px, py),
        )
        inside = (w0 > 0) & (w1 > 0) & (w2 > 0)
        keep = inside | (d2 < c.thr)
        a = dr.select(inside, d2, -d2) / c.sigma
    elif mode == "barycentric":
        m = dr.minimum(dr.minimum(w0, w1), w2)
        d = m * dr.abs(m)  # = sign(m) m^2
        keep = -d < c.thr
        a = d / c.sigma
    else:  # hard
        keep = inside01
        a = dr.zeros(t.Float, dr.width(w0))
    a = dr.select(keep, a, 0.0)
    wc0, wc1, wc2 = dr.clip(w0, 0.0, 1.0), dr.clip(w1, 0.0, 1.0), dr.clip(w2, 0.0, 1.0)
    wsum = dr.maximum(wc0 + wc1 + wc2, WSUM_EPS)
    wn = (wc0 / wsum, wc1 / wsum, wc2 / wsum)
    inv = wn[0] / z0 + wn[1] / z1 + wn[2] / z2
    zp = 1.0 / dr.select(inv > 0, inv, 1.0)
    rgb_ok = keep & (inv > 0) & (zp >= c.near) & (zp <= c.far)
    if not settings.double_sided:
        rgb_ok = rgb_ok & (area > 0)
    return Terms(a=a, keep=keep, inside01=inside01, zp=zp, wn=wn, rgb_ok=rgb_ok)


def coverage(t: Types, terms: Terms, settings):
    """D = sigmoid(a) where kept (1 for hard coverage), 0 elsewhere."""
    if settings.dist_mode == "hard":
        return dr.select(terms.keep, t.Float(1.0), 0.0)
    return dr.select(terms.keep, 1.0 / (1.0 + dr.exp(-terms.a)), 0.0)


def softplus(a):
    """log(1 + e^a), stable: max(a, 0) + log(1 + e^-|a|); derivative sigmoid(a)."""
    return dr.maximum(a, 0.0) + dr.log(1.0 + dr.exp(-dr.abs(a)))


def face_colour(t: Types, tex, bf, wn, settings, texels: int, c: Consts):
    """Colour c_f at each pair (step 7) from flat textures (B*F*T*3,), AD-attached -> 3 Float arrays."""
    if settings.texture_type == "vertex":
        base = bf * 9
        return tuple(
            wn[0] * dr.gather(t.Float, tex, base + ch, mode=SCATTER_MODE)
            + wn[1] * dr.gather(t.Float, tex, base + (3 + ch), mode=SCATTER_MODE)
            + wn[2] * dr.gather(t.Float, tex, base + (6 + ch), mode=SCATTER_MODE)
            for ch in range(3)
        )
    base = texel_base(t, bf, wn, texels, c)
    return tuple(dr.gather(t.Float, tex, base + ch, mode=SCATTER_MODE) for ch in range(3))


def texel_base(t: Types, bf, wn, texels: int, c: Consts):
    """Flat index of the red channel of each pair's surface texel (terms.texel_index)."""
    wd = [dr.detach(w) for w in wn]
    r = c.texels
    rm1 = r - 1.0
    i = dr.clip(dr.floor(wd[0] * r), 0.0, rm1)
    j = dr.clip(dr.floor(wd[1] * r), 0.0, rm1)
    lower = (rm1 - i - j) <= wd[2] * r
    idx = t.UInt32(dr.select(lower, j * r + i, (rm1 - j) * r + (rm1 - i)))
    return (bf * texels + idx) * 3


def _padded(n: int) -> int:
    """Per-pixel scatter targets are allocated with a power-of-two size: ReduceMode.Expand bakes
    the target size into the kernel, so this bounds the kernels per pass to one per size class."""
    return 1 << max(n - 1, 0).bit_length()


def _crop(t: Types, x, n: int):
    """The first n entries of a (padded) per-pixel array (a gather fused into its consumers)."""
    return x if dr.width(x) == n else dr.gather(type(x), x, dr.arange(t.UInt32, n))


def _targets(t: Types, n: int, count: int, value: float = 0.0, kind=None):
    """``count`` evaluated per-pixel arrays filled with ``value``. Allocating (evaluating) every
    scatter target *before* the scatters lets Dr.Jit fuse all scatters of one pass into one
    kernel; a target created between scatters would flush the queue and split it."""
    kind = kind or t.Float
    n = _padded(n)
    out = [dr.full(kind, value, n) for _ in range(count)]
    dr.make_opaque(*out)
    return out


def _add(target, value, index, active, mode=None):
    dr.scatter_add(target, value, index, active, mode=PIXEL_MODE if mode is None else mode)


@dataclass
class PixelState:
    """Per-pixel sums of a softmax forward pass, kept for the hand-written backward."""

    acc: object = None  # -sum softplus(a) (prod) or sum D (sum)
    shift: object = None  # softmax shift m (padded, see _padded)
    s0: object = None  # softmax denominator (background included)
    rgb: tuple = ()
    sel_rgb: object = None  # indices of the pairs that reach RGB
    sel_alpha: object = None  # indices of the pairs kept for alpha only


def rasterize(t: Types, fv, tex, pairs: Pairs, settings, c: Consts, n_pixels: int, n_faces: int, texels: int,
              state: PixelState | None = None):  # fmt: skip
    """Per-pixel (r, g, b, alpha) Float arrays of length n_pixels = B*H*W.

    Kernels: [pass 1] alpha sum + softmax shift (max) or z-buffer depth (min); [hard RGB only]
    winner's face id (min); [pass 2] the softmax sums or the winner's colour; then one small
    per-pixel kernel per output.
    """
    if dr.width(pairs.bf) == 0:  # nothing reaches any pixel: background, alpha 0, no gradient
        return tuple(dr.full(t.Float, v, n_pixels) for v in settings.background) + (dr.zeros(t.Float, n_pixels),)
    v = gather_face(t, fv, pairs.bf)
    terms = pair_terms(t, v, pairs.px, pairs.py, c, settings)
    pixel = pairs.pixel
    d = coverage(t, terms, settings)
    amode, dmode, softmax = settings.alpha_mode, settings.dist_mode, settings.rgb_mode == "softmax"

    # Pass 1: alpha (step 4) and the per-pixel statistic RGB needs -----------------------------
    (acc,) = _targets(t, n_pixels, 1)
    if amode == "prod" and dmode != "hard":
        _add(acc, -softplus(terms.a), pixel, terms.keep)
    elif amode == "sum":
        _add(acc, d, pixel, terms.keep)
    elif amode == "prod":  # hard coverage: any face not skipped
        _add(acc, t.Float(1.0), pixel, terms.keep)
    else:  # hard alpha: any D > 0.5
        _add(acc, t.Float(1.0), pixel, terms.keep & (dr.detach(d) > 0.5))
    if softmax:
        zt = (c.far - terms.zp) / c.depth_range
        (shift,) = _targets(t, n_pixels, 1, settings.bg_eps)  # a memset: no kernel per value
        dr.scatter_reduce(dr.ReduceOp.Max, shift, dr.detach(zt), pixel, terms.rgb_ok, mode=PIXEL_MODE)
        # per pair: 2 reaches RGB, 1 kept for alpha only, 0 skipped (a Bool output makes this
        # kernel much slower)
        code = dr.select(terms.rgb_ok, t.UInt32(2), dr.select(terms.keep, t.UInt32(1), t.UInt32(0)))
        # without AD, pass 1 keeps what pass 2 needs per pair (D, z~ and the colour key) instead
        # of pass 2 recomputing the pair's terms
        keep_terms = not (dr.grad_enabled(fv) or dr.grad_enabled(tex))
        kept = []
        if keep_terms:
            kept = [dr.detach(d), dr.detach(zt)]
            if settings.texture_type == "vertex":
                kept += [dr.detach(w) for w in terms.wn]
            else:
                kept.append(texel_base(t, pairs.bf, terms.wn, texels, c))
        dr.eval(acc, shift, code, *kept)
    else:
        zmin, fmin, has = zbuffer(t, terms, pairs, n_pixels, extra=acc)
    acc = _crop(t, acc, n_pixels)
    if amode == "prod" and dmode != "hard":
        alpha = 1.0 - dr.exp(acc)
    elif amode == "sum":
        alpha = acc / dr.opaque(t.Float, float(n_faces))
    else:
        alpha = dr.select(acc > 0, t.Float(1.0), 0.0)

    # Pass 2: RGB (step 8) ------------------------------------------------------------------------
    if softmax:
        # only the pairs that reach RGB (about half of them on a closed mesh: back faces drop out),
        # recomputed from the face arrays so that AD sees a second, smaller graph
        sums = _targets(t, n_pixels, 4)
        sel = dr.compress(code == 2)
        if state is not None:
            state.sel_rgb, state.sel_alpha = sel, dr.compress(code == 1)
        if dr.width(sel) > 0 and kept:
            pixel2 = dr.gather(t.UInt32, pixel, sel)
            d2, zt2 = dr.gather(t.Float, kept[0], sel), dr.gather(t.Float, kept[1], sel)
            if settings.texture_type == "vertex":
                base = dr.gather(t.UInt32, pairs.bf, sel) * 9
                wn2 = [dr.gather(t.Float, w, sel) for w in kept[2:5]]
                col = [sum(wn2[k] * dr.gather(t.Float, tex, base + (3 * k + ch)) for k in range(3)) for ch in range(3)]
            else:
                base = dr.gather(t.UInt32, kept[2], sel)
                col = [dr.gather(t.Float, tex, base + ch) for ch in range(3)]
            e = d2 * dr.exp((zt2 - dr.gather(t.Float, shift, pixel2)) / c.gamma)
            _add(sums[0], e, pixel2, True)
            for ch in range(3):
                _add(sums[ch + 1], e * col[ch], pixel2, True)
        elif dr.width(sel) > 0:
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
            _add(sums[0], e, pixel2, ok)
            for ch in range(3):
                _add(sums[ch + 1], e * col[ch], pixel2, ok)
        dr.eval(*sums)
        sums = [_crop(t, x, n_pixels) for x in sums]
        shift_p, shift = shift, _crop(t, shift, n_pixels)
        e_bg = dr.exp((c.bg_eps - shift) / c.gamma)
        s0 = sums[0] + e_bg
        rgb = tuple((sums[ch + 1] + e_bg * c.bg[ch]) / s0 for ch in range(3))
        if state is not None:
            state.acc, state.shift, state.s0, state.rgb = acc, shift_p, s0, rgb
    else:
        col = face_colour(t, tex, pairs.bf, terms.wn, settings, texels, c)
        win = _is_winner(t, terms, pairs, zmin, fmin)
        sums = _targets(t, n_pixels, 3)
        for ch in range(3):
            _add(sums[ch], col[ch], pixel, win)
        dr.eval(*sums)
        sums = [_crop(t, x, n_pixels) for x in sums]
        rgb = tuple(dr.select(has, sums[ch], c.bg[ch]) for ch in range(3))
    return rgb + (alpha,)


def zbuffer(t: Types, terms: Terms, pairs: Pairs, n_pixels: int, extra=None):
    """Per pixel: depth of the hard winner (inf where none), its flat face id b*F+f (0xFFFFFFFF
    where none), and whether there is one. ``extra``: a pending target evaluated with pass 1."""
    cand = terms.rgb_ok & terms.inside01
    zd = dr.detach(terms.zp)
    (zmin,) = _targets(t, n_pixels, 1, float("inf"))
    (fmin,) = _targets(t, n_pixels, 1, 0xFFFFFFFF, t.UInt32)
    dr.scatter_reduce(dr.ReduceOp.Min, zmin, zd, pairs.pixel, cand, mode=PIXEL_MODE)
    dr.eval(zmin, *([extra] if extra is not None else []))
    at_min = cand & (zd == dr.gather(t.Float, zmin, pairs.pixel))
    dr.scatter_reduce(dr.ReduceOp.Min, fmin, pairs.bf, pairs.pixel, at_min, mode=PIXEL_MODE)
    dr.eval(fmin)
    zmin, fmin = _crop(t, zmin, n_pixels), _crop(t, fmin, n_pixels)
    has = fmin != 0xFFFFFFFF
    return zmin, fmin, has


def _is_winner(t: Types, terms: Terms, pairs: Pairs, zmin, fmin):
    cand = terms.rgb_ok & terms.inside01
    return cand & (pairs.bf == dr.gather(t.UInt32, fmin, pairs.pixel))
