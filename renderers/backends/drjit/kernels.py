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

All scalars that change between calls (sigma, gamma, image size, ...) enter as opaque values
(cached, so that a call makes none), so a new value never compiles a new kernel. The common
modes' forward (:func:`forward`) and backward run as frozen phases (:func:`run`): after a
configuration's second call Dr.Jit replays the recorded kernels instead of tracing them again.
"""

from __future__ import annotations

import collections
import functools
import math
import os
from dataclasses import dataclass
from typing import NamedTuple

import drjit as dr

AREA_EPS = 1e-10  # |2-D signed area| floor for the barycentrics (spec step 2), as in terms.py
WSUM_EPS = 1e-5  # floor of the clipped barycentric sum (spec step 5), as in terms.py


# Per-pixel sums: atomics with in-packet pre-reduction. (The LLVM default for small targets,
# ReduceMode.Expand, evaluates every scatter in a kernel of its own.)
SCATTER_MODE = dr.ReduceMode.Local
# Per-pixel targets of the forward passes: one private copy of the target per thread, merged
# afterwards (no atomics; pairs of one face hit distinct pixels, so Local has nothing to reduce).
PIXEL_MODE = dr.ReduceMode.Expand


@dataclass(frozen=True)
class Types:
    """The Dr.Jit array types of one backend and precision."""

    Float: type
    UInt32: type
    Int32: type
    Bool: type


@functools.cache
def types_for(device_type: str, float64: bool) -> Types:
    if device_type == "cuda":
        import drjit.cuda.ad as m
    else:
        import drjit.llvm.ad as m
    return Types(m.Float64 if float64 else m.Float, m.UInt32, m.Int32, m.Bool)


# Opaque scalars are evaluated arrays of one entry: on CUDA each is an allocation and a
# host-to-device copy. They are immutable (no code here scatters into one or updates one in
# place: ``x += y`` on a Dr.Jit array rebinds x's own Python object, so never apply it to these),
# so the values of recent calls are kept and reused.
_OPAQUE_MAX = 64
_opaque_cache: collections.OrderedDict = collections.OrderedDict()
_consts_cache: collections.OrderedDict = collections.OrderedDict()


def _remember(cache: collections.OrderedDict, key, make):
    value = cache.get(key)
    if value is None:
        value = cache[key] = make()
        if len(cache) > _OPAQUE_MAX:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return value


def opaque(kind, value):
    """``dr.opaque(kind, value)``, cached (see above); value an int or a float (for floats the
    key also tells -0.0 from 0.0)."""
    key = (kind, value, math.copysign(1.0, value)) if isinstance(value, float) else (kind, value)
    return _remember(_opaque_cache, key, lambda: dr.opaque(kind, value))


class Consts(NamedTuple):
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
    """The opaque scalars of ``settings`` (cached per type, settings values and texels)."""
    bg = settings.background
    key = (t.Float, texels, settings.height, settings.width, settings.sigma, settings.gamma, settings.dist_eps,
           settings.near, settings.far, settings.bg_eps, bg, tuple(math.copysign(1.0, v) for v in bg))  # fmt: skip
    return _remember(_consts_cache, key, lambda: _make_consts(t, settings, texels))


def _make_consts(t: Types, settings, texels: int) -> Consts:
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


def _cumsum(x, n: int):
    """Inclusive prefix sum of a flat array of n entries (``dr.cumsum`` without its wrappers)."""
    return dr.block_prefix_reduce(dr.ReduceOp.Add, x, block_size=n, exclusive=False)


# Frozen phases -------------------------------------------------------------------------------
# Tracing (one Python call per Dr.Jit operation) and assembling the kernels' code cost far more
# host time than the small kernels themselves. The work between two host round trips (a size
# read back, a compress) is written as a *phase*: ``fn(static, *arrays)``, where ``static`` holds
# every Python value the traced code depends on (types, modes, sizes that are fixed per
# configuration, literals) and ``arrays`` every Dr.Jit input (evaluated arrays; the scalars that
# change between calls as opaque arrays). :func:`run` records each phase once per ``static``
# with ``dr.freeze`` and afterwards replays its kernels with the new inputs (other widths
# included) without tracing. So inside a phase: no readback, no compress, no Python decision on
# ``dr.width`` of an input whose width varies, no opaque scalar made there (they are inputs),
# and every kernel whose size varies reads one input of exactly its size directly (not by a
# gather): Dr.Jit infers a replayed kernel's size from its inputs.
FREEZE = hasattr(dr, "freeze") and os.environ.get("VMR_DRJIT_FREEZE", "1") != "0"  # 0: trace every call
_FROZEN_MAX = 64
_frozen_cache: collections.OrderedDict = collections.OrderedDict()


def _spec(x):
    """The NamedTuple structure of a phase argument or result (None: anything else; kids None:
    no NamedTuple inside). ``dr.freeze`` traverses plain tuples (fast) but not NamedTuples, so
    :func:`run` passes them as plain tuples and rebuilds them on the other side."""
    if isinstance(x, tuple):
        kids = tuple(_spec(v) for v in x)
        nested = any(k is not None for k in kids)
        if hasattr(type(x), "_fields"):
            return type(x), (kids if nested else None)
        if nested:
            return tuple, kids
    return None


def _plain(spec, x):
    if spec is None:
        return x
    if spec[1] is None:
        return tuple(x)
    return tuple([_plain(k, v) for k, v in zip(spec[1], x)])


def _build(spec, x):
    if spec is None:
        return x
    kind, kids = spec
    values = x if kids is None else [_build(k, v) for k, v in zip(kids, x)]
    return tuple(values) if kind is tuple else kind(*values)


class _Phase:
    """A frozen function's configuration and argument structure, in the closure of the frozen
    body: one opaque object with a precomputed hash (``dr.freeze`` traverses the closure on
    every call; a tuple would be traversed entry by entry)."""

    __slots__ = ("fn", "static", "args", "result", "_hash")

    def __init__(self, fn, static, args):
        self.fn, self.static, self.args, self.result = fn, static, args, None
        self._hash = hash((fn, static))

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return self is other

    def body(self, *flat):
        result = self.fn(self.static, *(_build(s, x) for s, x in zip(self.args, flat)))
        self.result = _spec(result)
        return _plain(self.result, result)


def run(fn, static, *arrays, widths=()):
    """``fn(static, *arrays)``, frozen per (fn, static) when :data:`FREEZE` (see above).

    ``widths``: the widths of the inputs whose width varies between calls. Where one is 1 the
    call is not frozen: Dr.Jit folds a gather from a one-entry array into a broadcast, so a
    kernel could lose the input its size is inferred from."""
    if not FREEZE or (widths and min(widths) < 2):
        return fn(static, *arrays)
    key = (fn, static)
    entry = _frozen_cache.get(key)
    if entry is None:  # a configuration seen once is traced as usual (recording costs more)
        _frozen_cache[key] = False
        if len(_frozen_cache) > _FROZEN_MAX:
            _frozen_cache.popitem(last=False)
        return fn(static, *arrays)
    if entry is False:  # seen before: record it
        phase = _Phase(fn, static, tuple(_spec(x) for x in arrays))
        # (a few recordings per phase and configuration: Dr.Jit records again where inputs
        # change between aligned and unaligned memory, or their widths start or stop coinciding)
        entry = _frozen_cache[key] = phase, dr.freeze(lambda *a: phase.body(*a), limit=16, warn_after=1 << 30)
        if len(_frozen_cache) > _FROZEN_MAX:
            _frozen_cache.popitem(last=False)
    else:
        _frozen_cache.move_to_end(key)
    phase, frozen = entry
    result = frozen(*(_plain(s, x) for s, x in zip(phase.args, arrays)))
    return _build(phase.result, result)


class Dims(NamedTuple):
    """Opaque scalars of one configuration's sizes (cached, see :func:`opaque`)."""

    last_face: object  # UInt32 B*F - 1
    n_faces_i: object  # F as Int32, Float and UInt32
    n_faces_f: object
    n_faces_u: object
    height_u: object  # H as UInt32
    hw_i: object  # H*W as Int32, Float and UInt32
    hw_f: object
    hw_u: object
    planes: tuple  # UInt32 k*H*W for k = 1, 2, 3 (offsets of the planes in (B, 4, H, W))


def dims_for(t: Types, n_bf: int, n_faces: int, height: int, width: int) -> Dims:
    key = (t, n_bf, n_faces, height, width)
    return _remember(_consts_cache, key, lambda: _make_dims(t, n_bf, n_faces, height, width))


def _make_dims(t: Types, n_bf: int, n_faces: int, height: int, width: int) -> Dims:
    U, hw = t.UInt32, height * width
    return Dims(
        last_face=opaque(U, n_bf - 1),
        n_faces_i=opaque(t.Int32, n_faces),
        n_faces_f=opaque(t.Float, float(n_faces)),
        n_faces_u=opaque(U, n_faces),
        height_u=opaque(U, height),
        hw_i=opaque(t.Int32, hw),
        hw_f=opaque(t.Float, float(hw)),
        hw_u=opaque(U, hw),
        planes=tuple(opaque(U, k * hw) for k in (1, 2, 3)),
    )


_FACE_IDS_MAX = 4
_face_ids_cache: collections.OrderedDict = collections.OrderedDict()


def face_ids(t: Types, n_bf: int):
    """0 .. n_bf-1 as an evaluated UInt32 array (cached for a few sizes; never written to)."""

    def make():
        ids = dr.arange(t.UInt32, n_bf)
        dr.make_opaque(ids)
        return ids

    value = _face_ids_cache.get((t, n_bf))
    if value is None:
        value = _face_ids_cache[(t, n_bf)] = make()
        if len(_face_ids_cache) > _FACE_IDS_MAX:
            _face_ids_cache.popitem(last=False)
    return value


def plane_index(t: Types, dims: Dims, n_pixels: int, hw: int):
    """Per pixel p = b*H*W + q: the index of its first plane in a (B, 4, H, W) array,
    b*4*H*W + q = p + 3*H*W*b (the image batch b without integer division where it is exact in
    floating point, see :func:`_div_small`); plane k is at this + k*H*W."""
    lane = dr.arange(t.UInt32, n_pixels)
    if n_pixels == hw:  # one image
        return lane
    if n_pixels < 2**24:
        batch = t.UInt32(_div_small(t.Int32, t.Float, t.Int32(lane), dims.hw_i, dims.hw_f))
    else:
        batch = lane // dims.hw_u
    return lane + batch * dims.planes[2]


class Boxes(NamedTuple):
    """Per face: lane count, first column / row and columns of its pixel box (Int32, and the
    columns as Float), the grown box, and the inclusive prefix sum of the counts."""

    cnt: object
    c0: object
    r0: object
    ncol: object
    ncol_f: object
    xlo: object
    xhi: object
    ylo: object
    yhi: object
    incl: object


def _boxes_phase(static, fv, bf, c: Consts) -> Boxes:
    """Each valid face's (all z > 0) conservative pixel box: floor / ceil of the grown box edges,
    clamped to the image, as ``binning.face_pixel_ranges``. bf: the face ids 0 .. B*F-1 (an
    evaluated array: the kernel's size follows it)."""
    (t,) = static
    F, U, I = t.Float, t.UInt32, t.Int32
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
    return Boxes(count, c0, r0, ncol, ncol_f, xlo, xhi, ylo, yhi, _cumsum(count, dr.width(bf)))


def _lanes(t: Types, bx: Boxes, offs, lane, face1_l):
    """(face, row, col) of candidate lanes, given 1 + each lane's face."""
    F, U, I = t.Float, t.UInt32, t.Int32
    face = face1_l - 1
    local = I(lane - dr.gather(U, offs, face))
    # local // ncol without integer division (scalarized on the CPU): a float estimate, corrected
    nc = dr.maximum(dr.gather(I, bx.ncol, face), 1)  # >= 1 (tail lanes of a packet gather 0)
    q = _div_small(I, F, local, nc, dr.gather(F, bx.ncol_f, face))
    row = dr.gather(I, bx.r0, face) + q
    col = dr.gather(I, bx.c0, face) + (local - q * nc)
    return face, row, col


def _lane_test_phase(static, bx: Boxes, marks, c: Consts, dims: Dims):
    """The exact grown-box test (``binning.in_grown_box``) of every candidate lane -> (keep
    mask, 1 + each lane's face, each face's first lane). ``marks``: zeros, one per lane.

    Lanes [offs[k], offs[k] + count[k]) belong to face k (offs: exclusive prefix sum). The
    owner of lane L is the largest k with offs[k] <= L (it has count > 0): one mark at offs[k]
    for every face k with offs[k] < total (several at one lane where faces without lanes precede
    it), then the inclusive prefix sum of the marks at L is that k plus one."""
    (t,) = static
    F, U = t.Float, t.UInt32
    offs = bx.incl - bx.cnt
    last = dr.gather(U, bx.incl, dims.last_face)  # = total, without a literal of it in the kernel
    dr.scatter_add(marks, U(1), offs, offs < last, mode=dr.ReduceMode.Direct)
    dr.eval(marks, offs)
    n = dr.width(marks)  # (only as the size of the prefix sum and the lane counter)
    face1 = _cumsum(marks, n)
    face, row, col = _lanes(t, bx, offs, dr.arange(U, n), face1)
    px, py = pixel_centre(t, row, col, c)
    keep = (
        (px >= dr.gather(F, bx.xlo, face)) & (px <= dr.gather(F, bx.xhi, face))
        & (py >= dr.gather(F, bx.ylo, face)) & (py <= dr.gather(F, bx.yhi, face))
    )
    return keep, face1, offs


class Candidates(NamedTuple):
    """What :func:`find_pairs` leaves for :func:`pairs_of`: the faces' boxes, their first lanes,
    1 + each lane's face, and the indices of the lanes that passed the test."""

    bx: Boxes
    offs: object
    face1: object
    kept: object


def find_pairs(t: Types, fv, c: Consts, dims: Dims, n_bf: int) -> Candidates | None:
    """Pixel-face pairs passing the exact grown-box test, expanded per face in Dr.Jit (no tiles):
    each face gets one lane per pixel of its conservative pixel box, and the lanes that pass are
    kept. Two phases, a readback of the number of lanes and a compress. fv: flat (B*F*9,)
    detached face vertices. None when no pair survives."""
    bx = run(_boxes_phase, (t,), fv, face_ids(t, n_bf), c, widths=(n_bf,))
    total = int(bx.incl[n_bf - 1])
    if total == 0:
        return None
    marks = dr.zeros(t.UInt32, total)
    dr.make_opaque(marks)
    keep, face1, offs = run(_lane_test_phase, (t,), bx, marks, c, dims, widths=(n_bf, total))
    kept = dr.compress(keep)
    if dr.width(kept) == 0:
        return None
    return Candidates(bx, offs, face1, kept)


def pairs_of(t: Types, cand: Candidates, c: Consts, dims: Dims, small: bool) -> Pairs:
    """The pairs of the kept lanes, face-major ((b, f, r, c) order, one face contiguous),
    unevaluated: the first kernel over the pairs computes them (see :func:`eval_with_pairs`)."""
    F, U, I = t.Float, t.UInt32, t.Int32
    face, row, col = _lanes(t, cand.bx, cand.offs, cand.kept, dr.gather(U, cand.face1, cand.kept))
    px, py = pixel_centre(t, row, col, c)
    if small:  # B*F < 2**24
        batch = U(_div_small(I, F, I(face), dims.n_faces_i, dims.n_faces_f))
    else:
        batch = face // dims.n_faces_u
    pixel = (batch * dims.height_u + U(row)) * c.width_u + U(col)
    return Pairs(face, pixel, px, py)


def face_box_pairs(t: Types, fv, c: Consts, n_bf: int, n_faces: int, height: int, width: int):
    """:func:`find_pairs` and :func:`pairs_of` (unevaluated) in one: :class:`Pairs` or None."""
    dims = dims_for(t, n_bf, n_faces, height, width)
    cand = find_pairs(t, fv, c, dims, n_bf)
    return None if cand is None else pairs_of(t, cand, c, dims, n_bf < 2**24)


def eval_with_pairs(pairs: Pairs, *args):
    """``dr.eval(*args)`` that also evaluates the pair arrays (in the same kernel where the sizes
    match: :func:`pairs_of` leaves them unevaluated for this)."""
    dr.eval(*args, pairs.bf, pairs.pixel, pairs.px, pairs.py)


def pixel_centre(t: Types, row, col, c: Consts):
    """px = (2c + 1 - W) / s, py = (H - 1 - 2r) / s, as binning.pixel_x / pixel_y (exact integers first)."""
    px = (t.Float(t.Int32(col) * 2 + 1) - c.width) / c.scale
    py = (c.height - t.Float(t.Int32(row) * 2 + 1)) / c.scale
    return px, py


class Pairs(NamedTuple):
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


def _alpha_sum(t: Types, acc, terms: Terms, d, pixel, settings):
    """Pass 1's alpha statistic (step 4) scattered into acc."""
    amode, dmode = settings.alpha_mode, settings.dist_mode
    if amode == "prod" and dmode != "hard":
        _add(acc, -softplus(terms.a), pixel, terms.keep)
    elif amode == "sum":
        _add(acc, d, pixel, terms.keep)
    elif amode == "prod":  # hard coverage: any face not skipped
        _add(acc, t.Float(1.0), pixel, terms.keep)
    else:  # hard alpha: any D > 0.5
        _add(acc, t.Float(1.0), pixel, terms.keep & (dr.detach(d) > 0.5))


def _alpha_of(t: Types, acc, settings, n_faces_f):
    """Alpha from the (cropped) pass-1 statistic; n_faces_f: F as an opaque Float."""
    if settings.alpha_mode == "prod" and settings.dist_mode != "hard":
        return 1.0 - dr.exp(acc)
    if settings.alpha_mode == "sum":
        return acc / n_faces_f
    return dr.select(acc > 0, t.Float(1.0), 0.0)


def _softmax_shift(t: Types, terms: Terms, d, pairs: Pairs, c: Consts, settings, n_pixels: int, texels: int,
                   keep_terms: bool):  # fmt: skip
    """Pass 1's softmax part: the shift target (a per-pixel max of z~), each pair's code (2
    reaches RGB, 1 kept for alpha only, 0 skipped: a Bool output makes this kernel much slower)
    and, where ``keep_terms`` (no AD), what pass 2 needs per pair (D, z~ and the colour key)
    instead of pass 2 recomputing the pair's terms."""
    zt = (c.far - terms.zp) / c.depth_range
    (shift,) = _targets(t, n_pixels, 1, settings.bg_eps)  # a memset: no kernel per value
    dr.scatter_reduce(dr.ReduceOp.Max, shift, dr.detach(zt), pairs.pixel, terms.rgb_ok, mode=PIXEL_MODE)
    code = dr.select(terms.rgb_ok, t.UInt32(2), dr.select(terms.keep, t.UInt32(1), t.UInt32(0)))
    kept = []
    if keep_terms:
        kept = [dr.detach(d), dr.detach(zt)]
        if settings.texture_type == "vertex":
            kept += [dr.detach(w) for w in terms.wn]
        else:
            kept.append(texel_base(t, pairs.bf, terms.wn, texels, c))
    return shift, code, kept


def _softmax_sums_kept(t: Types, tex, pairs: Pairs, kept, sel, shift, sums, c: Consts, settings):
    """Pass 2 from the kept per-pair terms, over the pairs ``sel`` that reach RGB."""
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
    _add(sums[0], e, pixel2, True)
    for ch in range(3):
        _add(sums[ch + 1], e * col[ch], pixel2, True)


def _softmax_rgb(t: Types, sums, shift, c: Consts, n_pixels: int):
    """(S0, rgb) per pixel from the evaluated (padded) softmax sums and shift."""
    sums = [_crop(t, x, n_pixels) for x in sums]
    e_bg = dr.exp((c.bg_eps - _crop(t, shift, n_pixels)) / c.gamma)
    s0 = sums[0] + e_bg
    return s0, tuple((sums[ch + 1] + e_bg * c.bg[ch]) / s0 for ch in range(3))


def rasterize(t: Types, fv, tex, pairs: Pairs, settings, c: Consts, n_pixels: int, n_faces: int, texels: int):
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
    (acc,) = _targets(t, n_pixels, 1)
    _alpha_sum(t, acc, terms, d, pixel, settings)
    if softmax:
        keep_terms = not (dr.grad_enabled(fv) or dr.grad_enabled(tex))
        shift, code, kept = _softmax_shift(t, terms, d, pairs, c, settings, n_pixels, texels, keep_terms)
        eval_with_pairs(pairs, acc, shift, code, *kept)
    else:
        zmin, fmin, has = zbuffer(t, terms, pairs, n_pixels, extra=acc)
    alpha = _alpha_of(t, _crop(t, acc, n_pixels), settings, opaque(t.Float, float(n_faces)))

    # Pass 2: RGB (step 8) ------------------------------------------------------------------------
    if softmax:
        # only the pairs that reach RGB (about half of them on a closed mesh: back faces drop out),
        # recomputed from the face arrays so that AD sees a second, smaller graph
        sums = _targets(t, n_pixels, 4)
        sel = dr.compress(code == 2)
        if dr.width(sel) > 0 and kept:
            _softmax_sums_kept(t, tex, pairs, kept, sel, shift, sums, c, settings)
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
        _, rgb = _softmax_rgb(t, sums, shift, c, n_pixels)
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


# The common modes without AD (``backward.supported``: euclidean, prod / sum alpha, softmax) ----
# The same passes as :func:`rasterize` (with ``keep_terms``), as frozen phases (see :func:`run`).


class Modes(NamedTuple):
    """The settings the traced code of the frozen passes depends on (part of their key), without
    the scalars that enter as opaque values: a new sigma must not record the phases again."""

    dist_mode: str
    alpha_mode: str
    rgb_mode: str
    texture_type: str
    double_sided: bool
    bg_eps: float  # the softmax shift's initial value (a memset)


def modes_of(settings) -> Modes:
    return Modes(settings.dist_mode, settings.alpha_mode, settings.rgb_mode, settings.texture_type,
                 settings.double_sided, settings.bg_eps)  # fmt: skip


@dataclass
class PixelState:
    """What a forward pass of the common modes leaves for the hand-written backward."""

    pairs: Pairs
    acc: object  # -sum softplus(a) (prod) or sum D (sum), padded (see _padded)
    shift: object  # softmax shift m (padded)
    s0: object  # softmax denominator (background included)
    rgb: tuple
    sel_rgb: object  # indices of the pairs that reach RGB
    sel_alpha: object  # indices of the pairs kept for alpha only


def _pass1_phase(static, fv, tex, cand: Candidates, c: Consts, dims: Dims):
    """The pairs, pass 1 (alpha statistic, softmax shift, the kept per-pair terms) and the masks
    of the pairs that reach RGB and (with ``want_alpha``) of those kept for alpha only."""
    t, modes, small, n_pixels, texels, want_alpha = static
    pairs = pairs_of(t, cand, c, dims, small)
    terms = pair_terms(t, gather_face(t, fv, pairs.bf), pairs.px, pairs.py, c, modes)
    d = coverage(t, terms, modes)
    (acc,) = _targets(t, n_pixels, 1)
    _alpha_sum(t, acc, terms, d, pairs.pixel, modes)
    shift, code, kept = _softmax_shift(t, terms, d, pairs, c, modes, n_pixels, texels, True)
    eval_with_pairs(pairs, acc, shift, code, *kept)
    masks = (code == 2, code == 1) if want_alpha else (code == 2,)
    dr.eval(*masks)  # one kernel for both
    return pairs, acc, shift, tuple(kept), masks


def _pass2_phase(static, tex, pairs: Pairs, kept, sel, acc, shift, c: Consts, dims: Dims):
    """Pass 2 (the softmax sums over the pairs ``sel`` that reach RGB, if any) and the outputs:
    the packed (4, B, H, W) image and (``want_state``) S0 and rgb for the backward."""
    t, modes, n_pixels, hw, want_state = static
    sums = _targets(t, n_pixels, 4)
    if sel is not None:
        _softmax_sums_kept(t, tex, pairs, kept, sel, shift, sums, c, modes)
    dr.eval(*sums)
    s0, rgb = _softmax_rgb(t, sums, shift, c, n_pixels)
    alpha = _alpha_of(t, _crop(t, acc, n_pixels), modes, dims.n_faces_f)
    packed = pack(t, rgb + (alpha,), dims, n_pixels, hw)
    out = (packed, s0, rgb) if want_state else (packed,)
    dr.eval(out)  # one kernel (where frozen, the outputs are evaluated anyway)
    return out


def forward(t: Types, fv, tex, settings, c: Consts, dims: Dims, n_bf: int, n_pixels: int, texels: int,
            want_state: bool):  # fmt: skip
    """The common modes without AD: (packed (B, 4, H, W) rgba, :class:`PixelState` or None).
    fv, tex: flat arrays without gradients. Four frozen phases (boxes, lane test, pass 1,
    pass 2) between a readback and the three compresses."""
    cand = find_pairs(t, fv, c, dims, n_bf)
    if cand is None:
        hw = settings.height * settings.width
        packed = pack(t, background(t, settings, n_pixels), dims, n_pixels, hw)
        return packed, (PixelState(None, None, None, None, (), None, None) if want_state else None)
    modes = modes_of(settings)
    n_kept = dr.width(cand.kept)
    widths = (n_bf, dr.width(cand.face1), n_kept)
    pairs, acc, shift, kept, masks = run(_pass1_phase, (t, modes, n_bf < 2**24, n_pixels, texels, want_state),
                                         fv, tex, cand, c, dims, widths=widths)  # fmt: skip
    sel_rgb = dr.compress(masks[0])
    sel_alpha = dr.compress(masks[1]) if want_state else None
    n_sel = dr.width(sel_rgb)
    out = run(_pass2_phase, (t, modes, n_pixels, settings.height * settings.width, want_state), tex, pairs, kept, sel_rgb if n_sel else None,
              acc, shift, c, dims, widths=(n_kept, n_sel) if n_sel else (n_kept,))  # fmt: skip
    if not want_state:
        return out[0], None
    packed, s0, rgb = out
    return packed, PixelState(pairs, acc, shift, s0, rgb, sel_rgb, sel_alpha)


def zbuffer(t: Types, terms: Terms, pairs: Pairs, n_pixels: int, extra=None):
    """Per pixel: depth of the hard winner (inf where none), its flat face id b*F+f (0xFFFFFFFF
    where none), and whether there is one. ``extra``: a pending target evaluated with pass 1."""
    cand = terms.rgb_ok & terms.inside01
    zd = dr.detach(terms.zp)
    (zmin,) = _targets(t, n_pixels, 1, float("inf"))
    (fmin,) = _targets(t, n_pixels, 1, 0xFFFFFFFF, t.UInt32)
    dr.scatter_reduce(dr.ReduceOp.Min, zmin, zd, pairs.pixel, cand, mode=PIXEL_MODE)
    eval_with_pairs(pairs, zmin, *([extra] if extra is not None else []))
    at_min = cand & (zd == dr.gather(t.Float, zmin, pairs.pixel))
    dr.scatter_reduce(dr.ReduceOp.Min, fmin, pairs.bf, pairs.pixel, at_min, mode=PIXEL_MODE)
    dr.eval(fmin)
    zmin, fmin = _crop(t, zmin, n_pixels), _crop(t, fmin, n_pixels)
    has = fmin != 0xFFFFFFFF
    return zmin, fmin, has


def _is_winner(t: Types, terms: Terms, pairs: Pairs, zmin, fmin):
    cand = terms.rgb_ok & terms.inside01
    return cand & (pairs.bf == dr.gather(t.UInt32, fmin, pairs.pixel))
