"""Pixel-face pair expansion of the "drjit" backend: from faces to the pairs that survive culling.

Each face's exact pixel box (the pixels whose centres pass the grown-box test,
``binning.in_grown_box``: narrowed from the conservative box of ``binning.face_pixel_ranges``)
is expanded in Dr.Jit (prefix sums, no torch ops, no compress) into one span per row, and each
span into its pairs, one lane each. In euclidean mode a span leaves out the columns that are
provably never kept (:func:`edge_columns`: a half-line per edge on each row), so no lane is
spent on them. Invariant: the pairs of one face are contiguous (face-major, then row-major), so
scatter-adds into the face arrays reduce within SIMD packets.
"""

from __future__ import annotations

from typing import NamedTuple

import drjit as dr

from .arrays import Consts, Dims, Types, cumsum, dims_for, div_small, face_ids
from .freeze import run
from .terms import cross, gather_face


class PairArrays(NamedTuple):
    """The pixel-face pairs of one call as flat Dr.Jit arrays (P,) (the torch backend's
    counterpart is ``binning.Pairs``). Concretely, pair k joins face ``bf[k]`` and pixel
    ``pixel[k]``, whose centre is (``px[k]``, ``py[k]``) in NDC."""

    bf: object  # UInt32 flat face id b*F + f
    pixel: object  # UInt32 flat pixel id (b*H + r)*W + c
    px: object
    py: object


class Boxes(NamedTuple):
    """Per face: the number of rows of its exact pixel box (0 for none), its first row, its
    first and last column (Int32), and the inclusive prefix sum of the row counts."""

    cnt: object
    r0: object
    c0: object
    c1: object
    incl: object


class Spans(NamedTuple):
    """Per row of a face's box (face-major, then top to bottom): the face, the row, the first
    column of the row's pairs, their number and the inclusive prefix sum of the numbers. The
    pairs of a span are the columns lo .. lo + cnt - 1 of its row."""

    face: object
    row: object
    lo: object
    cnt: object
    incl: object


class Candidates(NamedTuple):
    """What :func:`find_pairs` leaves for :func:`pairs_of`: the rows' spans, each pair's span
    (evaluated, one per pair) and each span's first pair."""

    spans: Spans
    span: object
    offs: object


def pixel_centre(t: Types, row, col, c: Consts):
    """px = (2c + 1 - W) / s, py = (H - 1 - 2r) / s, as binning.pixel_x / pixel_y (exact integers first)."""
    return pixel_x(t, col, c), pixel_y(t, row, c)


def pixel_x(t: Types, col, c: Consts):
    return (t.Float(t.Int32(col) * 2 + 1) - c.width) / c.scale


def pixel_y(t: Types, row, c: Consts):
    return (c.height - t.Float(t.Int32(row) * 2 + 1)) / c.scale


def column_of(x, c: Consts):
    """The inverse of :func:`pixel_x` in float column units: column c has centre x = (2c + 1 - W)
    / s, so c = (x s + W - 1) / 2."""
    return (x * c.scale + (c.width - 1.0)) * 0.5


def _corners_xy(t: Types, fv, face):
    """The x and y of each lane's face corners (3 each) from flat detached fv (B*F*9,)."""
    v = gather_face(t, fv, face)
    return [v[k][0] for k in range(3)], [v[k][1] for k in range(3)]


def _narrow(t: Types, first, last, below_first, above_last):
    """``first`` / ``last`` moved inwards past the indices that fail the exact test, at most two
    steps each: the floor / ceil estimates they start from are at most one index too wide (and
    never too narrow). ``below_first(i)``: index i fails on the low side; likewise above_last."""
    for _ in range(2):
        first = dr.select(below_first(first), first + 1, first)
        last = dr.select(above_last(last), last - 1, last)
    return first, last


def _boxes_phase(static, fv, bf, c: Consts) -> Boxes:
    """Each valid face's (all z > 0) exact pixel box: the columns and rows whose centres pass the
    grown-box test (``binning.in_grown_box``), an interval of each since the centres are monotone
    in the index. From the conservative floor / ceil box of ``binning.face_pixel_ranges``,
    clamped to the image, narrowed by :func:`_narrow`. bf: the face ids 0 .. B*F-1 (an
    evaluated array: the kernel's size follows it)."""
    (t,) = static
    U, I = t.UInt32, t.Int32
    v = gather_face(t, fv, bf)
    xs, ys, zs = [v[k][0] for k in range(3)], [v[k][1] for k in range(3)], [v[k][2] for k in range(3)]
    xmin = dr.minimum(dr.minimum(xs[0], xs[1]), xs[2])
    xmax = dr.maximum(dr.maximum(xs[0], xs[1]), xs[2])
    ymin = dr.minimum(dr.minimum(ys[0], ys[1]), ys[2])
    ymax = dr.maximum(dr.maximum(ys[0], ys[1]), ys[2])
    valid = (zs[0] > 0) & (zs[1] > 0) & (zs[2] > 0)
    xlo, xhi, ylo, yhi = xmin - c.grow, xmax + c.grow, ymin - c.grow, ymax + c.grow
    # column_of inverts pixel_x; row r has centre y = (H - 1 - 2r)/s  <=>  r = (H - 1 - y s)/2
    wm1, hm1 = c.width - 1.0, c.height - 1.0
    c0 = I(dr.clip(dr.floor(column_of(xlo, c)), 0.0, c.width))
    c1 = I(dr.clip(dr.ceil(column_of(xhi, c)), -1.0, wm1))
    r0 = I(dr.clip(dr.floor((hm1 - yhi * c.scale) * 0.5), 0.0, c.height))
    r1 = I(dr.clip(dr.ceil((hm1 - ylo * c.scale) * 0.5), -1.0, hm1))
    c0, c1 = _narrow(t, c0, c1, lambda i: pixel_x(t, i, c) < xlo, lambda i: pixel_x(t, i, c) > xhi)
    r0, r1 = _narrow(t, r0, r1, lambda i: pixel_y(t, i, c) > yhi, lambda i: pixel_y(t, i, c) < ylo)  # y falls with r
    nonempty = valid & (c1 >= c0) & (r1 >= r0)
    count = U(dr.select(nonempty, r1 - r0 + 1, 0))
    dr.eval(count, r0, c0, c1)
    return Boxes(count, r0, c0, c1, cumsum(count, dr.width(bf)))


def owners(t: Types, cnt, incl, marks):
    """Per lane L of the concatenated runs: its run k, the largest k with cnt[k] > 0 and
    offs[k] <= L, where offs = incl - cnt are the runs' first lanes (run k owns lanes offs[k] ..
    offs[k] + cnt[k] - 1) -> (k, offs). Every non-empty run writes its index at its first lane
    (distinct lanes: a plain scatter, no atomics), then the inclusive prefix maximum of the marks
    at L is k (the first non-empty run starts at lane 0). ``marks``: zeros, one per lane."""
    offs = incl - cnt
    dr.scatter(marks, dr.arange(t.UInt32, dr.width(cnt)), offs, cnt > 0)
    dr.eval(marks, offs)
    return dr.block_prefix_reduce(dr.ReduceOp.Max, marks, block_size=dr.width(marks), exclusive=False), offs


# Relative margin of the euclidean pre-cull (:func:`edge_columns`): columns are culled only where
# their squared distance to an edge's line is >= CULL_MARGIN thr, far past float32 rounding of
# either side (and of the column bounds: pass 1's keep needs d2 >= thr).
CULL_MARGIN = 1.02


def edge_columns(t: Types, x, y, py, c: Consts):
    """Of the pixels on a row with centre y = py: the columns [lo, hi] (Int32, clipped to
    [-1, W]) not provably culled in euclidean mode. A pixel is culled where it lies outside the
    line of some edge k (its cross product n_k with the pixel of the opposite sign to the face's
    area, so w_k < 0: not inside) at squared distance n_k^2 / |edge k|^2 >= CULL_MARGIN thr from
    that line: the whole face lies on the other side, so its distance d2 >= thr too and
    pair_terms' keep is False. On a row n_k is linear in px, so each edge culls a half-line of
    columns; the bounds are rounded outwards. x, y: the face's three corners (per lane)."""
    F, I = t.Float, t.Int32
    area = cross(x[1] - x[0], y[1] - y[0], x[2] - x[0], y[2] - y[0])
    sign = dr.select(area >= 0, 1.0, -1.0)  # barycentrics' clamped area: the sign of area, 0 as +
    big = c.width + 1.0
    lo, hi = dr.full(F, -1.0, dr.width(py)) - big, dr.full(F, 1.0, dr.width(py)) + big  # column units
    empty = dr.zeros(t.Bool, dr.width(py))
    for k in range(3):  # edge k: from corner k + 1 to corner k + 2, opposite corner k
        i, j = (k + 1) % 3, (k + 2) % 3
        ex, ey = x[j] - x[i], y[j] - y[i]
        r = dr.sqrt(c.thr * CULL_MARGIN * (ex * ex + ey * ey))
        # n_k = (py - y_i) ex - (px - x_i) ey: culled where sign * n_k <= -r, i.e. a u >= b for
        # u = px - x_i, a = sign ey, b = r + sign (py - y_i) ex (r > 0: a zero-length edge culls nothing)
        a = sign * ey
        b = r + sign * (py - y[i]) * ex
        bound = column_of(x[i] + b / dr.select(a == 0, 1.0, a), c)
        active = r > 0
        hi = dr.select(active & (a > 0), dr.minimum(hi, bound), hi)  # keep u < b / a
        lo = dr.select(active & (a < 0), dr.maximum(lo, bound), lo)  # keep u > b / a
        empty |= active & (a == 0) & (b <= 0)
    lo = I(dr.clip(dr.ceil(lo), -1.0, c.width))
    hi = I(dr.select(empty, -2.0, dr.clip(dr.floor(hi), -1.0, c.width)))
    return lo, hi


def beyond_an_edge(t: Types, fv, face, px, py, c: Consts):
    """Lanes (pixel centres (px, py) of faces ``face``) that :func:`edge_columns` culls (Bool):
    the per-pair view of the cull that :func:`find_pairs` applies per row."""
    x, y = _corners_xy(t, fv, face)
    lo, hi = edge_columns(t, x, y, py, c)
    col = t.Int32(dr.round(column_of(px, c)))
    return (col < lo) | (col > hi)


def _rows_phase(static, bx: Boxes, face, offs, fv, c: Consts) -> Spans:
    """The span of every row of every face's exact box: all its columns, or with ``cull``
    (euclidean mode) those that :func:`edge_columns` keeps. face, offs: each row's face and
    each face's first row (:func:`owners`)."""
    t, cull = static
    I = t.Int32
    row = dr.gather(I, bx.r0, face) + I(dr.arange(t.UInt32, dr.width(face)) - dr.gather(t.UInt32, offs, face))
    lo, hi = dr.gather(I, bx.c0, face), dr.gather(I, bx.c1, face)
    if cull:
        x, y = _corners_xy(t, fv, face)
        elo, ehi = edge_columns(t, x, y, pixel_y(t, row, c), c)
        lo, hi = dr.maximum(lo, elo), dr.minimum(hi, ehi)
    cnt = t.UInt32(dr.maximum(hi - lo + 1, 0))
    dr.eval(row, lo, cnt)
    return Spans(face, row, lo, cnt, cumsum(cnt, dr.width(face)))


def find_pairs(t: Types, fv, c: Consts, n_bf: int, cull: bool = False) -> Candidates | None:
    """Pixel-face pairs passing the exact grown-box test, expanded per face in Dr.Jit (no tiles):
    each face's exact pixel box, one span per row of it; with ``cull`` (only for
    ``dist_mode="euclidean"``) each span leaves out the columns provably never kept
    (:func:`edge_columns`). Two phases and two readbacks (the numbers of rows and of pairs),
    no compress; each row's face and each pair's span by :func:`owners`. fv: flat (B*F*9,) detached face vertices. None when no pair survives."""
    bx = run(_boxes_phase, (t,), fv, face_ids(t, n_bf), c, widths=(n_bf,))
    n_rows = int(bx.incl[n_bf - 1])
    if n_rows == 0:
        return None
    # each row's face and each pair's span, traced here rather than in a frozen phase: a scatter
    # target that only this code holds is written in place (a frozen phase's input is copied first)
    face, offs = owners(t, bx.cnt, bx.incl, dr.zeros(t.UInt32, n_rows))
    spans = run(_rows_phase, (t, cull), bx, face, offs, fv, c, widths=(n_bf, n_rows))
    n_pairs = int(spans.incl[n_rows - 1])
    if n_pairs == 0:
        return None
    span, offs = owners(t, spans.cnt, spans.incl, dr.zeros(t.UInt32, n_pairs))
    dr.eval(span)
    return Candidates(spans, span, offs)


def pairs_of(t: Types, cand: Candidates, c: Consts, dims: Dims, small: bool) -> PairArrays:
    """The pairs of the spans, face-major ((b, f, r, c) order, one face contiguous), unevaluated:
    the first kernel over the pairs computes them (see :func:`eval_with_pairs`)."""
    F, U, I = t.Float, t.UInt32, t.Int32
    sp, k = cand.spans, cand.span
    face = dr.gather(U, sp.face, k)
    row = dr.gather(I, sp.row, k)
    col = dr.gather(I, sp.lo, k) + I(dr.arange(U, dr.width(k)) - dr.gather(U, cand.offs, k))
    px, py = pixel_centre(t, row, col, c)
    if small:  # B*F < 2**24
        batch = U(div_small(I, F, I(face), dims.n_faces_i, dims.n_faces_f))
    else:
        batch = face // dims.n_faces_u
    pixel = (batch * dims.height_u + U(row)) * c.width_u + U(col)
    return PairArrays(face, pixel, px, py)


def face_box_pairs(t: Types, fv, c: Consts, n_bf: int, n_faces: int, height: int, width: int, cull: bool = False):
    """:func:`find_pairs` and :func:`pairs_of` (unevaluated) in one: :class:`PairArrays` or None."""
    dims = dims_for(t, n_bf, n_faces, height, width)
    cand = find_pairs(t, fv, c, n_bf, cull)
    return None if cand is None else pairs_of(t, cand, c, dims, n_bf < 2**24)


def eval_with_pairs(pairs: PairArrays, *args):
    """``dr.eval(*args)`` that also evaluates the pair arrays (in the same kernel where the sizes
    match: :func:`pairs_of` leaves them unevaluated for this)."""
    dr.eval(*args, pairs.bf, pairs.pixel, pairs.px, pairs.py)


def subset(pairs: PairArrays, sel) -> PairArrays:
    """The pairs at the indices ``sel`` (UInt32)."""
    return PairArrays(*(dr.gather(type(x), x, sel) for x in pairs))
