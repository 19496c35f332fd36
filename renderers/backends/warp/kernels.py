"""Warp kernels of the soft rasterizer (``../shared/spec/soft-rasterizer.md``), one source for CPU and CUDA.

Imported only by the backend's loader (it imports warp). :func:`kernels` builds, once per scalar
type (``wp.float32`` / ``wp.float64``), three kernels that follow ``renderers/backends/torch/terms.py``
term by term:

- ``forward`` (CUDA): one thread per pixel; it walks the face list of its 8x8 tile
  (``binning.tile_bins``) once (softmax sums by an online shift). ``forward_tiles`` (CPU): one
  thread per tile, face-major inside it (each face visits only its exact box's pixels in the tile,
  per row only its ``row_span``), the same per-pair step (``add_kept``) in the same per-pixel face
  order: bit-identical outputs. Both write the RGBA image and, for the backward, the per-pixel
  exp(L) = prod (1 - D) (soft prod) or D-sum (sum), m, the softmax denominator and the hard winner;
  ``forward_tiles`` with ``record`` also each pair's keep, nearest edge, D and z_p (the records:
  one entry per pixel of a face's exact box).
- ``backward``: one thread per face (face-major); it walks the pixels of the face's exact box
  (face_setup's ``exact``) and ``row_span``, the forward's pairs, recomputes the pair's terms (or,
  from the records, only the barycentric ones: keep, the edge, D and z_p read back) and adds its
  hand-derived contribution to dLoss/d(corners) (and to its vertex colours) in registers and to
  dLoss/d(texels) of its own face. A face's gradients are summed in a fixed pixel order. On CUDA the same kernel
  runs one thread per face and band of rows of its box (big faces would otherwise leave most of
  the GPU idle); each band's thread writes its own slot of a partial buffer and ``band_sum`` adds a
  face's slots in band order. No float atomics: gradients are bit-identical run to run on both devices.
- ``face_setup`` / ``tile_entries`` / ``tile_place``: per-face grown boxes, pixel ranges and tile
  entries (the torch functions of ``binning`` are their reference); on the CPU, per-tile counts
  and a one-thread counting sort (``tile_place``) instead of entries and a sort.
- ``forward`` applies the exact grown-box test (``binning.in_grown_box``) per pair and, in
  euclidean mode, ``beyond_edge``; the face-major kernels walk the exact box and, per row, the
  columns that ``row_span`` keeps (the same cull as a half-line per edge): both skip only pairs
  that are never kept.
- Rounding: w, w' and z_p divide exactly as the spec's formulas (the softmax multiplies z_p's
  rounding by 1/gamma); elsewhere (distances, a, the softmax exponent, the adjoints) the kernels
  multiply by per-face / per-call reciprocals.
- ``channels`` (4 RGBA, 1 alpha only: ``RasterSettings(channels="alpha")``): with 1 the forward
  computes no w', depth, RGB test, softmax or colour and writes a (B, 1, H, W) image, and the
  backward reads that image's gradient and adds coverage gradients only (no texture gradient).
  Alpha and its gradients are the same operations in the same order as with 4.

Modes are int kernel arguments (branches, not recompiles); sigma, gamma, image size, ... are
arguments too, so each scalar type compiles once per process (then cached on disk by warp).
"""

import warp as wp

from ...constants import (
    ALPHA_CODES,
    AREA_EPS,
    DIST_CODES,
    RGB_CODES,
    TEXTURE_CODES,
    WSUM_EPS,
    ZINV_EPS,
)

# No FMA contraction: every product is rounded on its own, on every device, as on the CPU and in
# torch; so a*b - a*b is exactly 0 (the cross products of a face shrunk to a point vanish, its area
# takes the AREA_EPS floor) and CUDA and CPU compute the same barycentrics.
wp.set_module_options({"fuse_fp": False})

# Mode codes the kernels branch on (int kernel arguments; ``renderers.constants`` derives every
# code from the settings' mode tuples, and ``constants.mode_codes`` maps a settings object to them).
EUCLIDEAN, BARYCENTRIC, HARD_COVERAGE = (DIST_CODES[m] for m in ("euclidean", "barycentric", "hard"))
PROD, SUM = ALPHA_CODES["prod"], ALPHA_CODES["sum"]
SOFTMAX = RGB_CODES["softmax"]
# Relative margin of the euclidean pre-cull (beyond_edge): a pair is culled only where its squared
# distance to an edge's line is >= 1.01 thr, far past float rounding of either computation.
CULL_MARGIN = 1.01
# Edges with |e|^2 below this count as points in the segment distances (their t is 0): 1 / |e|^2
# stays finite, and the two ends of such an edge are within 1e-15 of each other.
EDGE_MIN = 1e-30
VERTEX = TEXTURE_CODES["vertex"]


def _build_kernels(T):
    vec3 = wp.types.vector(length=3, dtype=T)
    zero = T(0.0)
    one = T(1.0)

    @wp.func
    def sigmoid_pair(a: T):
        """(sigmoid(a), 1 - sigmoid(a)) from one exp and one division, without overflow: with
        e = exp(-|a|), 1 / (1 + e) and e / (1 + e)."""
        e = wp.exp(-wp.abs(a))
        r = one / (one + e)
        if a < zero:
            return e * r, r
        return r, e * r

    @wp.func
    def load_corner(fv: wp.array(dtype=T), base: int, k: int):
        o = base + 3 * k
        return vec3(fv[o], fv[o + 1], fv[o + 2])

    @wp.struct
    class Face:
        """A face's corners and what the pair terms need of it alone: the doubled signed area, the
        same floored (clamped_area) and its reciprocal (and that squared), edge k (corner k to
        k + 1) as (ex, ey, ex^2 + ey^2), the reciprocals of the squared edge lengths (0 for edges
        shorter than EDGE_MIN: they count as points) and of the depths."""

        v0: vec3
        v1: vec3
        v2: vec3
        area: T
        ac: T
        iac: T
        iac2: T
        e0: vec3
        e1: vec3
        e2: vec3
        il: vec3
        iz: vec3

    @wp.func
    def edge_of(a: vec3, b: vec3):
        ex = b[0] - a[0]
        ey = b[1] - a[1]
        return vec3(ex, ey, ex * ex + ey * ey)

    @wp.func
    def inv_length2(e: vec3):
        out = zero
        if e[2] >= T(EDGE_MIN):
            out = one / e[2]
        return out

    @wp.func
    def load_face(fv: wp.array(dtype=T), bf: int):
        """Face bf of flat fv (B*F*9,) as a Face."""
        f = Face()
        f.v0 = load_corner(fv, bf * 9, 0)
        f.v1 = load_corner(fv, bf * 9, 1)
        f.v2 = load_corner(fv, bf * 9, 2)
        x0 = f.v0[0]
        y0 = f.v0[1]
        f.area = (f.v1[0] - x0) * (f.v2[1] - y0) - (f.v1[1] - y0) * (f.v2[0] - x0)
        f.ac = clamped_area(f.area)
        f.iac = one / f.ac
        f.iac2 = f.iac * f.iac
        f.e0 = edge_of(f.v0, f.v1)
        f.e1 = edge_of(f.v1, f.v2)
        f.e2 = edge_of(f.v2, f.v0)
        f.il = vec3(inv_length2(f.e0), inv_length2(f.e1), inv_length2(f.e2))
        f.iz = vec3(one / f.v0[2], one / f.v1[2], one / f.v2[2])
        return f

    @wp.func
    def seg_d2(a: vec3, e: vec3, il: T, px: T, py: T):
        """Squared distance from (px, py) to the segment from corner a along edge e = (ex, ey, |e|^2);
        il = 1 / |e|^2 (0: the segment counts as the point a)."""
        t = wp.clamp(((px - a[0]) * e[0] + (py - a[1]) * e[1]) * il, zero, one)
        dx = px - (a[0] + t * e[0])
        dy = py - (a[1] + t * e[1])
        return dx * dx + dy * dy

    @wp.func
    def seg_d2_bwd(ax: T, ay: T, ex: T, ey: T, il: T, px: T, py: T, g: T):
        """Adjoint of seg_d2 (corner (ax, ay), edge (ex, ey), il = 1 / |e|^2): dLoss/d(ax, ay, bx, by)
        (b = a + e) for dLoss/d(d2) = g."""
        traw = ((px - ax) * ex + (py - ay) * ey) * il
        t = wp.clamp(traw, zero, one)
        dx = px - (ax + t * ex)
        dy = py - (ay + t * ey)
        gdx = T(2.0) * g * dx
        gdy = T(2.0) * g * dy
        # d = p - (1 - t) a - t b
        gax = -(one - t) * gdx
        gay = -(one - t) * gdy
        gbx = -t * gdx
        gby = -t * gdy
        if il > zero and traw >= zero and traw <= one:
            gt = -(gdx * ex + gdy * ey)
            ux = px - ax
            uy = py - ay
            gnum = gt * il
            gl2 = -gt * traw * il
            gax += gnum * (-ex - ux) - T(2.0) * gl2 * ex
            gay += gnum * (-ey - uy) - T(2.0) * gl2 * ey
            gbx += gnum * ux + T(2.0) * gl2 * ex
            gby += gnum * uy + T(2.0) * gl2 * ey
        return gax, gay, gbx, gby

    @wp.func
    def clamped_area(area: T):
        ac = area
        if area >= zero:
            if area < T(AREA_EPS):
                ac = T(AREA_EPS)
        else:
            if area > -T(AREA_EPS):
                ac = -T(AREA_EPS)
        return ac

    @wp.func
    def pixel_x(c: int, width: int, scale: int):
        return T(2 * c + 1 - width) / T(scale)

    @wp.func
    def pixel_y(r: int, height: int, scale: int):
        return T(height - 1 - 2 * r) / T(scale)

    @wp.func
    def in_box(boxes: wp.array(dtype=T), bf: int, px: T, py: T):
        """Step 1, the exact test of binning.in_grown_box; boxes[4 bf:4 bf + 4] = grown (xlo, xhi, ylo, yhi)."""
        o = 4 * bf
        return px >= boxes[o] and px <= boxes[o + 1] and py >= boxes[o + 2] and py <= boxes[o + 3]

    @wp.func
    def box_columns(boxes: wp.array(dtype=T), bf: int, c0: int, c1: int, width: int, scale: int):
        """[c0, c1] narrowed to the columns whose centres pass the x half of in_box (an interval:
        pixel_x is monotone in c) -> (lo, hi), empty as hi < lo."""
        lo = c0
        while lo <= c1 and pixel_x(lo, width, scale) < boxes[4 * bf]:
            lo += 1
        hi = c1
        while hi >= lo and pixel_x(hi, width, scale) > boxes[4 * bf + 1]:
            hi -= 1
        return lo, hi

    @wp.func
    def box_rows(boxes: wp.array(dtype=T), bf: int, r0: int, r1: int, height: int, scale: int):
        """[r0, r1] narrowed to the rows whose centres pass the y half of in_box (pixel_y falls with r)."""
        lo = r0
        while lo <= r1 and pixel_y(lo, height, scale) > boxes[4 * bf + 3]:
            lo += 1
        hi = r1
        while hi >= lo and pixel_y(hi, height, scale) < boxes[4 * bf + 2]:
            hi -= 1
        return lo, hi

    @wp.struct
    class Cull:
        """What row_span needs of a face's edges, per face (cull_of), so that a row costs no square
        root and no division: for edge k (corner k along e_k), r[k] = sqrt(CULL_MARGIN thr |e_k|^2),
        a[k] = s e_k.y and sx[k] = s e_k.x (s = the sign of the clamped area) and ia[k] = 1 / a[k]
        (0 where a[k] = 0)."""

        r: vec3
        a: vec3
        ia: vec3
        sx: vec3

    @wp.func
    def cull_of(face: Face, thr: T):
        """The face's Cull (thr: the culling threshold T)."""
        sign = one
        if face.ac < zero:
            sign = -one
        t = thr * T(CULL_MARGIN)
        c = Cull()
        c.r = vec3(wp.sqrt(t * face.e0[2]), wp.sqrt(t * face.e1[2]), wp.sqrt(t * face.e2[2]))
        c.a = vec3(sign * face.e0[1], sign * face.e1[1], sign * face.e2[1])
        c.sx = vec3(sign * face.e0[0], sign * face.e1[0], sign * face.e2[0])
        ia0 = zero
        ia1 = zero
        ia2 = zero
        if c.a[0] != zero:
            ia0 = one / c.a[0]
        if c.a[1] != zero:
            ia1 = one / c.a[1]
        if c.a[2] != zero:
            ia2 = one / c.a[2]
        c.ia = vec3(ia0, ia1, ia2)
        return c

    @wp.func
    def edge_cull(corner: vec3, r: T, a: T, ia: T, sx: T, py: T, lo: T, hi: T, width: int, scale: int):
        """The row span (lo, hi) in float column units cut by the half-line of columns that the edge
        from ``corner`` culls (r, a, ia, sx: its entries of the face's Cull; see row_span) -> (lo, hi);
        hi < lo where it culls the row."""
        lo_new = lo
        hi_new = hi
        if r > zero:
            # s n = s ((py - y_i) ex - (px - x_i) ey) <= -r  <=>  a (px - x_i) >= b
            b = r + (py - corner[1]) * sx
            if a == zero:
                if b <= zero:
                    hi_new = lo - one
            else:
                # the column of x = x_i + b / a: c = (x s + W - 1) / 2 (b / a by the reciprocal: the
                # bound moves by rounding only, far inside the margin)
                bound = ((corner[0] + b * ia) * T(scale) + T(width - 1)) * T(0.5)
                if a > zero:
                    hi_new = wp.min(hi, bound)
                else:
                    lo_new = wp.max(lo, bound)
        return lo_new, hi_new

    @wp.func
    def row_span(face: Face, cull: Cull, py: T, c0: int, c1: int, dist_mode: int, width: int, scale: int):
        """Of the columns [c0, c1] of the row with centre y = py: the interval [lo, hi] (hi < lo:
        none) of those not provably culled in euclidean mode (all of them in the others; cull =
        cull_of(face, thr)). A pixel
        is culled where it lies outside the line of some edge (its cross product n_k with that edge
        of the opposite sign to the clamped area, so w_k < 0: not inside) at a distance >=
        sqrt(CULL_MARGIN thr) from that line: the face lies on the other side, so d2 >= thr and
        pair_terms' keep is 0. On a row n_k is linear in px, so each edge culls a half-line of
        columns; the bounds are rounded outwards (the margin is far above their rounding). The
        forward and the backward walk the same columns (the same function of the same values)."""
        if dist_mode != EUCLIDEAN:
            return c0, c1
        lo = T(c0)
        hi = T(c1)
        # the edge opposite corner k runs from corner k + 1 along edge k + 1
        lo, hi = edge_cull(face.v1, cull.r[1], cull.a[1], cull.ia[1], cull.sx[1], py, lo, hi, width, scale)
        lo, hi = edge_cull(face.v2, cull.r[2], cull.a[2], cull.ia[2], cull.sx[2], py, lo, hi, width, scale)
        lo, hi = edge_cull(face.v0, cull.r[0], cull.a[0], cull.ia[0], cull.sx[0], py, lo, hi, width, scale)
        if hi < lo:
            return c0, c0 - 1
        return wp.max(c0, int(wp.ceil(lo))), wp.min(c1, int(wp.floor(hi)))

    @wp.func
    def beyond_edge(face: Face, n: vec3, thr: T):
        """1 where the pair is provably not kept in euclidean mode: the pixel is outside the line of
        some edge k (n_k, its cross product with the edge from corner k + 1 to k + 2, of the
        opposite sign to the area: w_k < 0, not inside) and at squared distance n_k^2 / |edge|^2
        >= CULL_MARGIN thr from it; the whole face lies on the other side of that line, so d2 >= thr."""
        t = thr * T(CULL_MARGIN)
        ac = face.ac
        out = int(0)  # noqa: UP018
        if n[0] * ac < zero and n[0] * n[0] >= t * face.e1[2]:
            out = 1
        if n[1] * ac < zero and n[1] * n[1] >= t * face.e2[2]:
            out = 1
        if n[2] * ac < zero and n[2] * n[2] >= t * face.e0[2]:
            out = 1
        return out

    @wp.struct
    class Pair:
        """pair_terms' values of one pixel-face pair (inside the grown box)."""

        keep: int  # not skipped (step 3)
        inside01: int  # all w in [0, 1]
        inside: int  # all w > 0
        a: T  # the sigmoid's argument
        edge: int  # euclidean: the lowest-index edge k of least distance (corner k to k + 1); else 0
        n: vec3  # the cross products n_k of the pixel with the edge opposite corner k
        w: vec3  # raw barycentrics n_k / clamped area (0 in euclidean mode without want_depth)
        wsum: T  # with want_depth and keep: the sum of the clipped w ...
        sc: T  # ... floored (WSUM_EPS)
        wc: vec3  # the clipped w
        wn: vec3  # w' = wc / sc
        q: T  # sum_k w'_k / z_k (not with a record code)
        zp: T  # z_p

    @wp.func
    def pair_terms(face: Face, px: T, py: T, thr: T, inv_sigma: T, dist_mode: int, want_depth: int, cull: int,
                   code: int):  # fmt: skip
        """Steps 2-5 for a pixel-face pair inside the grown box -> Pair (inv_sigma = 1 / sigma).
        ``code`` >= 0: the pair's record_code from the forward: keep and the edge come from it, and
        neither the distances, a, q nor z_p are computed (0: the caller reads z_p back); -1:
        everything is computed.
        Without ``want_depth`` (alpha only, back faces) the w' fields and z_p are 0, not computed;
        so are they where keep is 0, and in euclidean mode w too (inside from the signs of n). With ``cull`` (euclidean), beyond_edge's pairs return at once
        (keep 0). w, w' and z_p divide as the spec's formulas do (the softmax multiplies z_p's
        rounding by 1/gamma); a and the distances use the face's reciprocals."""
        p = Pair()
        x0 = face.v0[0]
        y0 = face.v0[1]
        x1 = face.v1[0]
        y1 = face.v1[1]
        x2 = face.v2[0]
        y2 = face.v2[1]
        ac = face.ac
        n = vec3(
            (x1 - px) * (y2 - py) - (y1 - py) * (x2 - px),
            (x2 - px) * (y0 - py) - (y2 - py) * (x0 - px),
            (x0 - px) * (y1 - py) - (y0 - py) * (x1 - px),
        )
        p.n = n
        if cull != 0 and dist_mode == EUCLIDEAN and beyond_edge(face, n, thr) != 0:
            return p  # never kept
        keep = int(1)  # noqa: UP018  (warp: int() makes a dynamic variable; a literal is a constant)
        w0 = zero
        w1 = zero
        w2 = zero
        if want_depth != 0 or dist_mode != EUCLIDEAN:
            w0 = n[0] / ac
            w1 = n[1] / ac
            w2 = n[2] / ac
            if w0 >= zero and w0 <= one and w1 >= zero and w1 <= one and w2 >= zero and w2 <= one:
                p.inside01 = 1
            if w0 > zero and w1 > zero and w2 > zero:
                p.inside = 1
        else:  # euclidean without w' (alpha only, back faces): w_k > 0 where n_k has the sign of ac
            if ac > zero:
                if n[0] > zero and n[1] > zero and n[2] > zero:
                    p.inside = 1
            elif n[0] < zero and n[1] < zero and n[2] < zero:
                p.inside = 1
        p.w = vec3(w0, w1, w2)
        if code >= 0:
            keep = code & 1
            p.edge = code >> 1
        elif dist_mode == EUCLIDEAN:
            # d2 = the least of the three segment distances, the tie rule of renderers.constants:
            # the lowest-index nearest edge takes the gradient
            s01 = seg_d2(face.v0, face.e0, face.il[0], px, py)
            s12 = seg_d2(face.v1, face.e1, face.il[1], px, py)
            s20 = seg_d2(face.v2, face.e2, face.il[2], px, py)
            best = s01
            if s12 < best:
                p.edge = 1
                best = s12
            if s20 < best:
                p.edge = 2
                best = s20
            if p.inside != 0:
                p.a = best * inv_sigma
            else:
                if best >= thr:
                    keep = 0
                p.a = -best * inv_sigma
        elif dist_mode == BARYCENTRIC:
            m = wp.min(wp.min(w0, w1), w2)
            d = wp.sign(m) * m * m
            if -d >= thr:
                keep = 0
            p.a = d * inv_sigma
        else:
            if p.inside01 == 0:
                keep = 0
        p.keep = keep
        if want_depth != 0 and keep != 0:  # (w' and z_p of a dropped pair are never read)
            wc = vec3(wp.clamp(w0, zero, one), wp.clamp(w1, zero, one), wp.clamp(w2, zero, one))
            p.wc = wc
            p.wsum = wc[0] + wc[1] + wc[2]
            sc = wp.max(p.wsum, T(WSUM_EPS))
            p.sc = sc
            wn = vec3(wc[0] / sc, wc[1] / sc, wc[2] / sc)
            p.wn = wn
            if code < 0:
                p.q = wn[0] / face.v0[2] + wn[1] / face.v1[2] + wn[2] / face.v2[2]
                p.zp = one / wp.max(p.q, T(ZINV_EPS))
        return p

    @wp.func
    def record_code(p: Pair):
        """What the backward reads back of a pair's terms (pair_terms' ``code``): keep | edge << 1."""
        return p.keep | (p.edge << 1)

    @wp.func
    def record_base(exact: wp.array(dtype=wp.int32), rec_off: wp.array(dtype=wp.int32), bf: int):
        """(base, columns): the record of face bf's pixel (r, c) of its exact box is base + r columns
        + c (records face-major, then row-major over the exact box; rec_off[bf] its first)."""
        o = 4 * bf
        nc = exact[o + 1] - exact[o] + 1
        return rec_off[bf] - exact[o + 2] * nc - exact[o], nc

    @wp.func
    def depth_wanted(face: Face, rgb_on: int, double_sided: int):
        """pair_terms' want_depth for the pairs of a face: w' and z_p are read only where the pair may
        reach RGB (reaches_rgb), so not for a back face unless double_sided."""
        out = int(0)  # noqa: UP018
        if rgb_on != 0 and (double_sided != 0 or face.area > zero):
            out = 1
        return out

    @wp.func
    def reaches_rgb(keep: int, zp: T, area: T, near: T, far: T, double_sided: int):
        ok = int(0)  # noqa: UP018
        if keep != 0 and zp >= near and zp <= far:
            if double_sided != 0 or area > zero:
                ok = 1
        return ok

    @wp.func
    def texel_of(wn: vec3, R: int):
        fr = T(R)
        i = wp.clamp(int(wp.floor(wn[0] * fr)), 0, R - 1)
        j = wp.clamp(int(wp.floor(wn[1] * fr)), 0, R - 1)
        idx = (R - 1 - j) * R + (R - 1 - i)
        if T(R - 1 - i - j) <= wn[2] * fr:
            idx = j * R + i
        return idx

    @wp.func
    def face_colour(tex: wp.array(dtype=T), tbase: int, wn: vec3, tex_mode: int, R: int):
        """c_f at p (step 7); tbase = flat index of texel 0 of the face."""
        if tex_mode == VERTEX:
            c = vec3(zero, zero, zero)
            for k in range(3):
                o = tbase + 3 * k
                c += wn[k] * vec3(tex[o], tex[o + 1], tex[o + 2])
            return c
        o = tbase + 3 * texel_of(wn, R)
        return vec3(tex[o], tex[o + 1], tex[o + 2])

    @wp.func
    def geom_bwd(face: Face, p: Pair, px: T, py: T, inv_sigma: T, dist_mode: int, ga: T, gzp: T, gwn0: T, gwn1: T,
                 gwn2: T):  # fmt: skip
        """Adjoint of pair_terms' a, z_p and w' (p: the pair's Pair; ga, gzp, gwn = dLoss/d(a, z_p,
        w')) -> dLoss/d(x0, y0, z0, x1, y1, z1, x2, y2, z2). Terms whose adjoint inputs are all 0
        are skipped (they would add zeros). Scalars throughout: warp merges a vec3 assigned under a
        branch through memory."""
        x0 = face.v0[0]
        y0 = face.v0[1]
        x1 = face.v1[0]
        y1 = face.v1[1]
        x2 = face.v2[0]
        y2 = face.v2[1]
        gx0 = zero
        gy0 = zero
        gz0 = zero
        gx1 = zero
        gy1 = zero
        gz1 = zero
        gx2 = zero
        gy2 = zero
        gz2 = zero
        w = p.w
        gw0 = zero
        gw1 = zero
        gw2 = zero
        if gzp != zero or gwn0 != zero or gwn1 != zero or gwn2 != zero:
            wc = p.wc
            wn = p.wn
            iz = face.iz
            isc = one / p.sc
            # depth: zp = 1 / max(q, ZINV_EPS), q = sum wn_k / z_k (so 1 / q^2 = zp^2); no gradient
            # through the floor of q, where zp = 1 / ZINV_EPS (> far: such a pair has gzp = 0 anyway)
            h0 = gwn0
            h1 = gwn1
            h2 = gwn2
            if gzp != zero and p.zp < one / T(ZINV_EPS):
                gq = -gzp * (p.zp * p.zp)
                h0 = gwn0 + gq * iz[0]
                h1 = gwn1 + gq * iz[1]
                h2 = gwn2 + gq * iz[2]
                gz0 = -gq * wn[0] * (iz[0] * iz[0])
                gz1 = -gq * wn[1] * (iz[1] * iz[1])
                gz2 = -gq * wn[2] * (iz[2] * iz[2])
            # normalisation and clipping of w
            gsc = zero
            if p.wsum >= T(WSUM_EPS):
                gsc = -(h0 * wc[0] + h1 * wc[1] + h2 * wc[2]) * (isc * isc)
            if w[0] >= zero and w[0] <= one:
                gw0 = h0 * isc + gsc
            if w[1] >= zero and w[1] <= one:
                gw1 = h1 * isc + gsc
            if w[2] >= zero and w[2] <= one:
                gw2 = h2 * isc + gsc
        # coverage
        if dist_mode == EUCLIDEAN:
            gd2 = ga * inv_sigma
            if p.inside == 0:
                gd2 = -gd2
            if gd2 != zero:
                # edge k runs from corner k to corner k + 1 (mod 3)
                ax = x0
                ay = y0
                e = face.e0
                il = face.il[0]
                if p.edge == 1:
                    ax = x1
                    ay = y1
                    e = face.e1
                    il = face.il[1]
                elif p.edge == 2:
                    ax = x2
                    ay = y2
                    e = face.e2
                    il = face.il[2]
                gax, gay, gbx, gby = seg_d2_bwd(ax, ay, e[0], e[1], il, px, py, gd2)
                if p.edge == 0:
                    gx0 = gax
                    gy0 = gay
                    gx1 = gbx
                    gy1 = gby
                elif p.edge == 1:
                    gx1 = gax
                    gy1 = gay
                    gx2 = gbx
                    gy2 = gby
                else:
                    gx2 = gax
                    gy2 = gay
                    gx0 = gbx
                    gy0 = gby
        elif dist_mode == BARYCENTRIC:
            m = wp.min(wp.min(w[0], w[1]), w[2])
            gm = (ga * inv_sigma) * T(2.0) * wp.sign(m) * m
            # the tie rule: the lowest-index smallest barycentric takes the gradient
            if w[0] <= w[1] and w[0] <= w[2]:
                gw0 = gw0 + gm
            elif w[1] <= w[2]:
                gw1 = gw1 + gm
            else:
                gw2 = gw2 + gm
        if gw0 != zero or gw1 != zero or gw2 != zero:
            n = p.n
            # w_k = n_k / ac
            gac = -(gw0 * n[0] + gw1 * n[1] + gw2 * n[2]) * face.iac2
            gn0 = gw0 * face.iac
            gn1 = gw1 * face.iac
            gn2 = gw2 * face.iac
            # n0 = (x1-px)(y2-py) - (y1-py)(x2-px)
            gx1 += gn0 * (y2 - py)
            gy2 += gn0 * (x1 - px)
            gy1 += -gn0 * (x2 - px)
            gx2 += -gn0 * (y1 - py)
            # n1 = (x2-px)(y0-py) - (y2-py)(x0-px)
            gx2 += gn1 * (y0 - py)
            gy0 += gn1 * (x2 - px)
            gy2 += -gn1 * (x0 - px)
            gx0 += -gn1 * (y2 - py)
            # n2 = (x0-px)(y1-py) - (y0-py)(x1-px)
            gx0 += gn2 * (y1 - py)
            gy1 += gn2 * (x0 - px)
            gy0 += -gn2 * (x1 - px)
            gx1 += -gn2 * (y0 - py)
            # area (gradient blocked where it was clamped)
            if face.ac == face.area:
                gx0 += gac * (y1 - y2)
                gx1 += gac * (y2 - y0)
                gx2 += gac * (y0 - y1)
                gy0 += gac * (x2 - x1)
                gy1 += gac * (x0 - x2)
                gy2 += gac * (x1 - x0)
        return gx0, gy0, gz0, gx1, gy1, gz1, gx2, gy2, gz2

    @wp.kernel(enable_backward=False)
    def face_setup(
        fv: wp.array(dtype=T),
        height: int,
        width: int,
        scale: int,
        grow: T,
        tile_size: int,
        n_faces: int,
        tiles_x: int,
        tiles_y: int,
        count_tiles: int,
        boxes: wp.array(dtype=T),
        ranges: wp.array(dtype=wp.int32),
        n_tiles: wp.array(dtype=wp.int32),
        tile_counts: wp.array(dtype=wp.int32),
        exact: wp.array(dtype=wp.int32),
        n_records: wp.array(dtype=wp.int32),
        face_offset: int,
    ):
        """Per face bf: its grown box (binning.face_boxes, in T), its inclusive pixel ranges
        c0, c1, r0, r1 (binning.face_pixel_ranges, in float64 like it; empty: c1 = c0 - 1 and
        r1 = r0 - 1) and the number of tiles the ranges overlap (0 for an empty or invalid face).
        With ``count_tiles``: also tile_counts[key + 1] += 1 for every tile key the face overlaps
        (tile_counts (B*TY*TX + 1,) zeroed; integer adds, so any order gives the same counts).
        Also the exact box: the ranges narrowed to the pixels that pass in_box (box_columns,
        box_rows; exact[4 bf:4 bf + 4] = c0, c1, r0, r1, empty as c1 < c0 or r1 < r0) and its
        number of pixels (n_records, the forward's pair records of the face). Faces bf = tid +
        face_offset (the CPU splits the launch at image boundaries: a face counts only tiles of its
        image)."""
        bf = wp.tid() + face_offset
        base = bf * 9
        x0 = fv[base]
        x1 = fv[base + 3]
        x2 = fv[base + 6]
        y0 = fv[base + 1]
        y1 = fv[base + 4]
        y2 = fv[base + 7]
        valid = fv[base + 2] > zero and fv[base + 5] > zero and fv[base + 8] > zero
        xlo = wp.min(wp.min(x0, x1), x2) - grow
        xhi = wp.max(wp.max(x0, x1), x2) + grow
        ylo = wp.min(wp.min(y0, y1), y2) - grow
        yhi = wp.max(wp.max(y0, y1), y2) + grow
        o = 4 * bf
        boxes[o] = xlo
        boxes[o + 1] = xhi
        boxes[o + 2] = ylo
        boxes[o + 3] = yhi
        # the same float64 operations in the same order as binning.face_pixel_ranges
        s = wp.float64(scale)
        two = wp.float64(2.0)
        one64 = wp.float64(1.0)
        w64 = wp.float64(width)
        h64 = wp.float64(height)
        hm1 = wp.float64(height - 1)
        lo = wp.float64(-1.0)
        c0 = wp.max(int(wp.clamp(wp.floor((wp.float64(xlo) * s + w64 - one64) / two), lo, w64)), 0)
        c1 = wp.min(int(wp.clamp(wp.ceil((wp.float64(xhi) * s + w64 - one64) / two), lo, w64)), width - 1)
        r0 = wp.max(int(wp.clamp(wp.floor((hm1 - wp.float64(yhi) * s) / two), lo, h64)), 0)
        r1 = wp.min(int(wp.clamp(wp.ceil((hm1 - wp.float64(ylo) * s) / two), lo, h64)), height - 1)
        n = int(0)  # noqa: UP018
        if not valid or c1 < c0 or r1 < r0:
            c1 = c0 - 1
            r1 = r0 - 1
        else:
            n = (c1 / tile_size - c0 / tile_size + 1) * (r1 / tile_size - r0 / tile_size + 1)
        ranges[o] = c0
        ranges[o + 1] = c1
        ranges[o + 2] = r0
        ranges[o + 3] = r1
        n_tiles[bf] = n
        ec0, ec1 = box_columns(boxes, bf, c0, c1, width, scale)
        er0, er1 = box_rows(boxes, bf, r0, r1, height, scale)
        exact[o] = ec0
        exact[o + 1] = ec1
        exact[o + 2] = er0
        exact[o + 3] = er1
        n_records[bf] = wp.max(ec1 - ec0 + 1, 0) * wp.max(er1 - er0 + 1, 0)
        if count_tiles != 0 and n > 0:
            b = bf / n_faces
            for ty in range(r0 / tile_size, r1 / tile_size + 1):
                for tx in range(c0 / tile_size, c1 / tile_size + 1):
                    wp.atomic_add(tile_counts, (b * tiles_y + ty) * tiles_x + tx + 1, 1)

    @wp.kernel(enable_backward=False)
    def tile_entries(
        ranges: wp.array(dtype=wp.int32),
        ends: wp.array(dtype=wp.int64),
        n_faces: int,
        tile_size: int,
        tiles_x: int,
        tiles_y: int,
        keys: wp.array(dtype=wp.int32),
        faces: wp.array(dtype=wp.int32),
    ):
        """Face bf's tile entries (tile key (b TY + ty) TX + tx, face f) at [ends[bf-1], ends[bf]),
        tile rows then columns, as binning.tile_bins enumerates them before its stable sort."""
        bf = wp.tid()
        end = ends[bf]
        start = wp.int64(0)
        if bf > 0:
            start = ends[bf - 1]
        if end == start:
            return
        b = bf / n_faces
        f = bf - b * n_faces
        o = 4 * bf
        tc0 = ranges[o] / tile_size
        tc1 = ranges[o + 1] / tile_size
        tr0 = ranges[o + 2] / tile_size
        tr1 = ranges[o + 3] / tile_size
        e = start
        for ty in range(tr0, tr1 + 1):
            for tx in range(tc0, tc1 + 1):
                keys[e] = (b * tiles_y + ty) * tiles_x + tx
                faces[e] = f
                e += wp.int64(1)

    @wp.kernel(enable_backward=False)
    def tile_place(
        ranges: wp.array(dtype=wp.int32),
        n_faces: int,
        tile_size: int,
        tiles_x: int,
        tiles_y: int,
        cursor: wp.array(dtype=wp.int32),
        faces: wp.array(dtype=wp.int32),
        face_offset: int,
    ):
        """The CPU's counting sort of the tile entries: face f of bf = tid + face_offset goes to slot
        cursor[key]++ of each tile key it overlaps; cursor (B*TY*TX,) starts at the tiles' offsets.
        Each launch runs on one CPU thread over whole images (a face's keys are those of its image),
        faces in bf order, so each tile lists its faces in increasing f: the order binning.tile_bins'
        stable sort gives."""
        bf = wp.tid() + face_offset
        c0 = int(ranges[4 * bf])
        c1 = int(ranges[4 * bf + 1])
        r0 = int(ranges[4 * bf + 2])
        r1 = int(ranges[4 * bf + 3])
        if c1 < c0 or r1 < r0:
            return
        b = bf / n_faces
        f = bf - b * n_faces
        for ty in range(r0 / tile_size, r1 / tile_size + 1):
            for tx in range(c0 / tile_size, c1 / tile_size + 1):
                slot = wp.atomic_add(cursor, (b * tiles_y + ty) * tiles_x + tx, 1)
                faces[slot] = f

    @wp.func
    def pair_coverage(p: Pair, dist_mode: int):
        """(D, 1 - D) of a kept pair (step 3): (1, 0) for hard coverage."""
        if dist_mode == HARD_COVERAGE:
            return one, zero
        return sigmoid_pair(p.a)

    @wp.func
    def acc_start(dist_mode: int, alpha_mode: int):
        """add_kept's acc before any face: 1 for the product of soft prod, else 0."""
        out = zero
        if alpha_mode == PROD and dist_mode != HARD_COVERAGE:
            out = one
        return out

    @wp.func
    def add_kept(
        tex: wp.array(dtype=T),
        bf: int,
        f: int,
        inside01: int,
        d: T,
        omd: T,
        wn: vec3,
        zp: T,
        area: T,
        texels: int,
        tex_r: int,
        inv_gamma: T,
        near: T,
        far: T,
        far_minus_near: T,
        dist_mode: int,
        alpha_mode: int,
        rgb_mode: int,
        tex_mode: int,
        double_sided: int,
        rgb_on: int,
        acc: T,
        aux: T,
        shift: T,
        num: vec3,
        den: T,
        best_z: T,
        best_f: int,
    ):
        """The forward's step for a kept pair (pair_terms' keep != 0; its inside01, D and 1 - D
        (pair_coverage), w', z_p and area) of face f (flat bf): the pixel's running state (acc = prod (1 - D) = exp(L) (soft
        prod, from 1) or sum of D (sum, from 0); aux = 1 - prod (1 - D) (soft prod, from 0) or
        1 where any face is kept (prod with hard coverage) / any D > 0.5 (hard alpha); the softmax
        shift, num, den; the hard winner's depth and face) -> the same state with the pair added.
        Faces must come in increasing f. (Soft prod keeps both products: aux += acc D is
        accurate where alpha is small, acc *= 1 - D where it is near 1.)

        The softmax sums are relative to the running shift (online softmax): when a face raises
        the shift, the sums so far are rescaled, so one pass gives the same sums as the spec's two
        passes relative to the final shift m; the background starts them at weight 1 (inv_gamma =
        1 / gamma)."""
        acc_new = acc
        aux_new = aux
        if alpha_mode == PROD:
            if dist_mode == HARD_COVERAGE:
                aux_new = one
            else:
                aux_new = aux + acc * d
                acc_new = acc * omd
        elif alpha_mode == SUM:
            acc_new = acc + d
        else:
            if d > T(0.5):
                aux_new = one
        shift_new = shift
        # (scalars, not a vec3, where assigned under a branch: warp merges a vec3 through memory)
        num0 = num[0]
        num1 = num[1]
        num2 = num[2]
        den_new = den
        z_new = best_z
        f_new = best_f
        if rgb_on != 0 and reaches_rgb(1, zp, area, near, far, double_sided) != 0:
            if rgb_mode == SOFTMAX:
                zt = (far - zp) / far_minus_near
                rescale = one  # (x * 1 = x: the sums unchanged where the shift stays)
                if zt > shift:
                    rescale = wp.exp((shift - zt) * inv_gamma)
                    shift_new = zt
                wgt = d * wp.exp((zt - shift_new) * inv_gamma)
                cf = face_colour(tex, bf * texels * 3, wn, tex_mode, tex_r)
                num0 = num0 * rescale + wgt * cf[0]
                num1 = num1 * rescale + wgt * cf[1]
                num2 = num2 * rescale + wgt * cf[2]
                den_new = den * rescale + wgt
            elif inside01 != 0:
                if best_f < 0 or zp < best_z:
                    z_new = zp
                    f_new = f
        return acc_new, aux_new, shift_new, vec3(num0, num1, num2), den_new, z_new, f_new

    @wp.func
    def next_pair(face: Face, cull: Cull, r: int, c: int, hi: int, r_last: int, c0: int, c1: int, dist_mode: int,
                  height: int, width: int, scale: int):  # fmt: skip
        """The walk of forward_tiles over a face's pairs: from column c of row r (hi: the last column
        of row r's span), the first pair at or after it -> (r, c, hi), rows up to r_last, the columns
        of each row those of row_span(face, cull, ., c0, c1, ...); r > r_last when none is left."""
        r_ = r
        c_ = c
        hi_ = hi
        while c_ > hi_ and r_ <= r_last:
            r_ += 1
            if r_ <= r_last:
                c_, hi_ = row_span(face, cull, pixel_y(r_, height, scale), c0, c1, dist_mode, width, scale)
        return r_, c_, hi_

    @wp.func
    def visit_pair(
        pr: Pair,
        face: Face,
        tex: wp.array(dtype=T),
        bf: int,
        f: int,
        b: int,
        rem: int,
        idx: int,
        want_depth: int,
        record: int,
        texels: int,
        tex_r: int,
        inv_gamma: T,
        near: T,
        far: T,
        far_minus_near: T,
        dist_mode: int,
        alpha_mode: int,
        rgb_mode: int,
        tex_mode: int,
        double_sided: int,
        rgb_on: int,
        hw: int,
        channels: int,
        alpha_at: int,
        rgba: wp.array(dtype=T),
        acc_out: wp.array(dtype=T),
        shift_out: wp.array(dtype=T),
        den_out: wp.array(dtype=T),
        winner_out: wp.array(dtype=wp.int32),
        depth_out: wp.array(dtype=T),
        rec_d: wp.array(dtype=T),
        rec_z: wp.array(dtype=T),
        rec_code: wp.array(dtype=wp.uint8),
    ):
        """forward_tiles' step for one pair (pr, pair_terms' at pixel rem = r W + c of image b) of face
        f (flat bf): with ``record`` its record at idx, then, if kept, add_kept on the pixel's state
        (held in the outputs, see forward_tiles)."""
        d = one
        omd = zero
        if pr.keep != 0:
            d, omd = pair_coverage(pr, dist_mode)
        if record != 0:  # (the backward reads D and z_p of kept pairs only, z_p with want_depth)
            rec_code[idx] = wp.uint8(record_code(pr))
            if pr.keep != 0:
                rec_d[idx] = d
                if want_depth != 0:
                    rec_z[idx] = pr.zp
        if pr.keep != 0:  # (the state of the pixel is read and written for kept pairs only)
            pix = b * hw + rem
            o = (b * channels) * hw + rem
            r_ = zero
            g_ = zero
            b_ = zero
            if rgb_on != 0:
                r_ = rgba[o]
                g_ = rgba[o + hw]
                b_ = rgba[o + 2 * hw]
            acc, aux, shift, num, den, best_z, best_f = add_kept(
                tex, bf, f, pr.inside01, d, omd, pr.wn, pr.zp, face.area, texels, tex_r, inv_gamma, near, far,
                far_minus_near, dist_mode, alpha_mode, rgb_mode, tex_mode, double_sided, rgb_on,
                acc_out[pix], rgba[o + alpha_at], shift_out[pix], vec3(r_, g_, b_), den_out[pix],
                depth_out[pix], int(winner_out[pix]),
            )  # fmt: skip
            acc_out[pix] = acc
            rgba[o + alpha_at] = aux
            shift_out[pix] = shift
            if rgb_on != 0:
                rgba[o] = num[0]
                rgba[o + hw] = num[1]
                rgba[o + 2 * hw] = num[2]
            den_out[pix] = den
            depth_out[pix] = best_z
            winner_out[pix] = best_f

    @wp.func
    def write_pixel(
        fv: wp.array(dtype=T),
        tex: wp.array(dtype=T),
        b: int,
        rem: int,
        pix: int,
        hw: int,
        px: T,
        py: T,
        n_faces: int,
        texels: int,
        tex_r: int,
        inv_sigma: T,
        thr: T,
        background: vec3,
        dist_mode: int,
        alpha_mode: int,
        rgb_mode: int,
        tex_mode: int,
        has_tex: int,
        channels: int,
        acc: T,
        aux: T,
        shift: T,
        num: vec3,
        den: T,
        best_z: T,
        best_f: int,
        rgba: wp.array(dtype=T),
        acc_out: wp.array(dtype=T),
        shift_out: wp.array(dtype=T),
        den_out: wp.array(dtype=T),
        winner_out: wp.array(dtype=wp.int32),
        depth_out: wp.array(dtype=T),
    ):
        """A pixel's final state (add_kept's) -> its RGBA (or alpha) and the backward's per-pixel
        values. The hard winner's w' is recomputed from its face (the same pair_terms, the same bits)."""
        # acc is what the backward reads: exp(L) (soft prod: the factor of every pair's alpha
        # gradient), the D-sum (sum), unused otherwise
        alpha = aux
        if alpha_mode == SUM:
            alpha = acc / T(n_faces)
        o = (b * channels) * hw + rem
        if channels == 4:
            colour = background
            if rgb_mode == SOFTMAX:
                colour = num / den
            elif best_f >= 0 and has_tex != 0:
                bf = b * n_faces + best_f
                pr = pair_terms(load_face(fv, bf), px, py, thr, inv_sigma, dist_mode, 1, 0, -1)
                colour = face_colour(tex, bf * texels * 3, pr.wn, tex_mode, tex_r)
            rgba[o] = colour[0]
            rgba[o + hw] = colour[1]
            rgba[o + 2 * hw] = colour[2]
        rgba[o + (channels - 1) * hw] = alpha
        acc_out[pix] = acc
        shift_out[pix] = shift
        den_out[pix] = den
        winner_out[pix] = best_f
        if best_f >= 0:
            depth_out[pix] = best_z
        else:
            depth_out[pix] = -one

    @wp.kernel(enable_backward=False)
    def forward(
        fv: wp.array(dtype=T),
        boxes: wp.array(dtype=T),
        tex: wp.array(dtype=T),
        offsets: wp.array(dtype=wp.int32),
        tile_faces: wp.array(dtype=wp.int32),
        n_faces: int,
        height: int,
        width: int,
        scale: int,
        tiles_x: int,
        tiles_y: int,
        tile_size: int,
        texels: int,
        tex_r: int,
        sigma: T,
        gamma: T,
        thr: T,
        near: T,
        far: T,
        far_minus_near: T,
        bg_eps: T,
        background: vec3,
        dist_mode: int,
        alpha_mode: int,
        rgb_mode: int,
        tex_mode: int,
        double_sided: int,
        has_tex: int,
        channels: int,
        pixel_offset: int,
        rgba: wp.array(dtype=T),
        acc_out: wp.array(dtype=T),
        shift_out: wp.array(dtype=T),
        den_out: wp.array(dtype=T),
        winner_out: wp.array(dtype=wp.int32),
        depth_out: wp.array(dtype=T),
    ):
        """One thread per pixel (CUDA): the faces of its tile, in increasing f, in one pass."""
        pix = wp.tid() + pixel_offset
        hw = height * width
        b = pix // hw
        rem = pix - b * hw
        r = rem // width
        c = rem - r * width
        tile = (b * tiles_y + r // tile_size) * tiles_x + c // tile_size
        start = int(offsets[tile])
        end = int(offsets[tile + 1])
        px = pixel_x(c, width, scale)
        py = pixel_y(r, height, scale)
        # channels 4: RGBA; 1: alpha only (no depth, no RGB tests, sums or colour)
        rgb_on = int(0)  # noqa: UP018
        if channels == 4:
            rgb_on = 1
        inv_sigma = one / sigma
        inv_gamma = one / gamma
        acc = acc_start(dist_mode, alpha_mode)
        aux = zero
        shift = bg_eps
        num = background
        den = one
        best_z = zero
        best_f = int(-1)  # noqa: UP018
        for e in range(start, end):
            f = int(tile_faces[e])
            bf = b * n_faces + f
            if not in_box(boxes, bf, px, py):
                continue
            face = load_face(fv, bf)
            pr = pair_terms(face, px, py, thr, inv_sigma, dist_mode, depth_wanted(face, rgb_on, double_sided), 1, -1)
            if pr.keep != 0:
                d, omd = pair_coverage(pr, dist_mode)
                acc, aux, shift, num, den, best_z, best_f = add_kept(
                    tex, bf, f, pr.inside01, d, omd, pr.wn, pr.zp, face.area, texels, tex_r, inv_gamma, near, far,
                    far_minus_near,
                    dist_mode, alpha_mode, rgb_mode, tex_mode, double_sided, rgb_on,
                    acc, aux, shift, num, den, best_z, best_f,
                )  # fmt: skip
        write_pixel(fv, tex, b, rem, pix, hw, px, py, n_faces, texels, tex_r, inv_sigma, thr, background,
                    dist_mode, alpha_mode, rgb_mode, tex_mode, has_tex, channels,
                    acc, aux, shift, num, den, best_z, best_f,
                    rgba, acc_out, shift_out, den_out, winner_out, depth_out)  # fmt: skip

    @wp.kernel(enable_backward=False)
    def forward_tiles(
        fv: wp.array(dtype=T),
        boxes: wp.array(dtype=T),
        tex: wp.array(dtype=T),
        offsets: wp.array(dtype=wp.int32),
        tile_faces: wp.array(dtype=wp.int32),
        exact: wp.array(dtype=wp.int32),
        rec_off: wp.array(dtype=wp.int32),
        n_faces: int,
        height: int,
        width: int,
        scale: int,
        tiles_x: int,
        tiles_y: int,
        tile_size: int,
        texels: int,
        tex_r: int,
        sigma: T,
        gamma: T,
        thr: T,
        near: T,
        far: T,
        far_minus_near: T,
        bg_eps: T,
        background: vec3,
        dist_mode: int,
        alpha_mode: int,
        rgb_mode: int,
        tex_mode: int,
        double_sided: int,
        has_tex: int,
        channels: int,
        record: int,
        tile_offset: int,
        rgba: wp.array(dtype=T),
        acc_out: wp.array(dtype=T),
        shift_out: wp.array(dtype=T),
        den_out: wp.array(dtype=T),
        winner_out: wp.array(dtype=wp.int32),
        depth_out: wp.array(dtype=T),
        rec_d: wp.array(dtype=T),
        rec_z: wp.array(dtype=T),
        rec_code: wp.array(dtype=wp.uint8),
    ):
        """One thread per tile (CPU), face-major inside it: each face of the tile's list (increasing
        f) visits only the pixels of its exact box (``exact``, face_setup's) in the tile, per row only
        those of row_span, so no thread walks the pixels a face's box misses or the pixels provably
        never kept. With ``record``, each pair visited leaves its record_code in rec_code, its D in
        rec_d and its z_p in rec_z at its record (record_base; rec_off from face_setup's n_records), for the backward:
        the backward walks the same pairs (the same exact box and row_span). Each pixel sees the same faces in the same order as
        in ``forward``, with the same pair_terms and add_kept, and the pairs skipped here are not kept
        there, so the outputs are bit-identical to it. Between faces
        the pixel states live in the outputs: acc in acc_out, aux in the alpha channel, shift in
        shift_out, num in the RGB channels, den in den_out, the winner in depth_out / winner_out."""
        tile = wp.tid() + tile_offset
        hw = height * width
        per_image = tiles_y * tiles_x
        b = tile // per_image
        t = tile - b * per_image
        ty = t // tiles_x
        tx = t - ty * tiles_x
        ra = ty * tile_size
        rb = wp.min(ra + tile_size, height) - 1
        ca = tx * tile_size
        cb = wp.min(ca + tile_size, width) - 1
        rgb_on = int(0)  # noqa: UP018
        if channels == 4:
            rgb_on = 1
        inv_sigma = one / sigma
        inv_gamma = one / gamma
        alpha_at = (channels - 1) * hw
        acc0 = acc_start(dist_mode, alpha_mode)
        for r in range(ra, rb + 1):
            for c in range(ca, cb + 1):
                rem = r * width + c
                pix = b * hw + rem
                o = (b * channels) * hw + rem
                acc_out[pix] = acc0
                rgba[o + alpha_at] = zero
                shift_out[pix] = bg_eps
                if rgb_on != 0:
                    rgba[o] = background[0]
                    rgba[o + hw] = background[1]
                    rgba[o + 2 * hw] = background[2]
                den_out[pix] = one
                depth_out[pix] = zero
                winner_out[pix] = -1
        for e in range(int(offsets[tile]), int(offsets[tile + 1])):
            f = int(tile_faces[e])
            bf = b * n_faces + f
            fr0 = wp.max(int(exact[4 * bf + 2]), ra)
            fr1 = wp.min(int(exact[4 * bf + 3]), rb)
            fc0 = wp.max(int(exact[4 * bf]), ca)
            fc1 = wp.min(int(exact[4 * bf + 1]), cb)
            face = load_face(fv, bf)
            cull = cull_of(face, thr)  # (row_span's per-face part, once per face)
            want_depth = depth_wanted(face, rgb_on, double_sided)
            rbase = int(0)  # noqa: UP018
            rcols = int(0)  # noqa: UP018
            if record != 0:
                rbase, rcols = record_base(exact, rec_off, bf)
            # the face's pairs in the tile (rows fr0..fr1, per row the columns of row_span), two per
            # step: the pair terms of both (independent chains of divisions) come before either is
            # added; a step past the last pair recomputes that pair and drops it
            r, c, hi = next_pair(face, cull, fr0 - 1, fc0, fc0 - 1, fr1, fc0, fc1, dist_mode, height, width, scale)
            while r <= fr1:
                r2, c2, hi2 = next_pair(face, cull, r, c + 1, hi, fr1, fc0, fc1, dist_mode, height, width, scale)
                second = int(1)  # noqa: UP018
                if r2 > fr1:
                    second = 0
                rs = wp.min(r2, fr1)
                cs = wp.where(second != 0, c2, c)
                pa = pair_terms(face, pixel_x(c, width, scale), pixel_y(r, height, scale), thr, inv_sigma, dist_mode,
                                want_depth, 0, -1)  # fmt: skip
                pb = pair_terms(face, pixel_x(cs, width, scale), pixel_y(rs, height, scale), thr, inv_sigma, dist_mode,
                                want_depth, 0, -1)  # fmt: skip
                visit_pair(pa, face, tex, bf, f, b, r * width + c, rbase + r * rcols + c, want_depth, record,
                           texels, tex_r, inv_gamma, near, far, far_minus_near, dist_mode, alpha_mode, rgb_mode,
                           tex_mode, double_sided, rgb_on, hw, channels, alpha_at,
                           rgba, acc_out, shift_out, den_out, winner_out, depth_out, rec_d, rec_z, rec_code)  # fmt: skip
                if second != 0:
                    visit_pair(pb, face, tex, bf, f, b, r2 * width + c2, rbase + r2 * rcols + c2, want_depth, record,
                               texels, tex_r, inv_gamma, near, far, far_minus_near, dist_mode, alpha_mode, rgb_mode,
                               tex_mode, double_sided, rgb_on, hw, channels, alpha_at,
                               rgba, acc_out, shift_out, den_out, winner_out, depth_out, rec_d, rec_z, rec_code)  # fmt: skip
                    r, c, hi = next_pair(face, cull, r2, c2 + 1, hi2, fr1, fc0, fc1, dist_mode, height, width, scale)
                else:
                    r = r2
        for r in range(ra, rb + 1):
            py = pixel_y(r, height, scale)
            for c in range(ca, cb + 1):
                px = pixel_x(c, width, scale)
                rem = r * width + c
                pix = b * hw + rem
                o = (b * channels) * hw + rem
                num = vec3(zero, zero, zero)
                if rgb_on != 0:
                    num = vec3(rgba[o], rgba[o + hw], rgba[o + 2 * hw])
                write_pixel(fv, tex, b, rem, pix, hw, px, py, n_faces, texels, tex_r, inv_sigma, thr, background,
                            dist_mode, alpha_mode, rgb_mode, tex_mode, has_tex, channels,
                            acc_out[pix], rgba[o + alpha_at], shift_out[pix], num, den_out[pix],
                            depth_out[pix], int(winner_out[pix]),
                            rgba, acc_out, shift_out, den_out, winner_out, depth_out)  # fmt: skip

    @wp.kernel(enable_backward=False)
    def backward(
        fv: wp.array(dtype=T),
        boxes: wp.array(dtype=T),
        tex: wp.array(dtype=T),
        ranges: wp.array(dtype=wp.int32),
        exact: wp.array(dtype=wp.int32),
        rec_off: wp.array(dtype=wp.int32),
        rec_d: wp.array(dtype=T),
        rec_z: wp.array(dtype=T),
        rec_code: wp.array(dtype=wp.uint8),
        n_faces: int,
        height: int,
        width: int,
        scale: int,
        texels: int,
        tex_r: int,
        sigma: T,
        gamma: T,
        thr: T,
        near: T,
        far: T,
        far_minus_near: T,
        dist_mode: int,
        alpha_mode: int,
        rgb_mode: int,
        tex_mode: int,
        double_sided: int,
        channels: int,
        recorded: int,
        face_offset: int,
        rows_per_thread: int,
        band_slots: wp.array(dtype=wp.int32),
        banded: int,
        rgba: wp.array(dtype=T),
        acc_in: wp.array(dtype=T),
        shift_in: wp.array(dtype=T),
        den_in: wp.array(dtype=T),
        winner_in: wp.array(dtype=wp.int32),
        grad_rgba: wp.array(dtype=T),
        grad_fv: wp.array(dtype=T),
        grad_tex: wp.array(dtype=T),
    ):
        """One thread per face (CPU; per face and band of rows on CUDA): the pairs of the face's exact
        box and row_span, the forward's. With ``recorded`` (the forward's pair records: forward_tiles
        with ``record``), each pair's keep, edge, D and z_p are read back instead of recomputed.

        Each thread owns one gradient slot and is the only one to write it (plain read-modify-writes,
        no atomics): slot bf (``banded`` 0: grad_fv (B*F*9,) and grad_tex are the gradients), or with
        ``banded`` the slot ``band_slots[bf] + band`` of a partial buffer (9 and texels * 3 entries per
        slot) that ``band_sum`` then adds up per face in band order."""
        # bands are the slow launch dimension: neighbouring threads work on different faces
        chunk, i = wp.tid()
        bf = i + face_offset
        b = bf // n_faces
        f = bf - b * n_faces
        # this thread's rows of the face's pixel range: [ra, rb]
        ra = int(ranges[4 * bf + 2]) + chunk * rows_per_thread
        rb = wp.min(int(ranges[4 * bf + 3]), ra + rows_per_thread - 1)
        if ra > rb:
            return
        # those of the exact box, its columns: [c0, c1]
        ra = wp.max(ra, int(exact[4 * bf + 2]))
        rb = wp.min(rb, int(exact[4 * bf + 3]))
        c0 = int(exact[4 * bf])
        c1 = int(exact[4 * bf + 1])
        rbase = int(0)  # noqa: UP018
        rcols = int(0)  # noqa: UP018
        if recorded != 0:
            rbase, rcols = record_base(exact, rec_off, bf)
        tbase = bf * texels * 3
        slot = bf
        if banded != 0:
            slot = int(band_slots[bf]) + chunk
        gbase = slot * 9  # this thread's corner gradients
        gtbase = slot * texels * 3  # and texel / vertex-colour gradients
        face = load_face(fv, bf)
        cull = cull_of(face, thr)  # (row_span's per-face part, once per face)
        g0 = vec3(zero, zero, zero)
        g1 = vec3(zero, zero, zero)
        g2 = vec3(zero, zero, zero)
        # vertex colours: dLoss/d(colour k) of this face, summed in registers in pixel order like
        # g0..g2 and added once at the end (on the CPU into zeros: the same bits as adding per pair)
        gt0 = vec3(zero, zero, zero)
        gt1 = vec3(zero, zero, zero)
        gt2 = vec3(zero, zero, zero)
        hw = height * width
        # channels 4: RGBA; 1: alpha only (coverage gradients alone, no texture gradients)
        rgb_on = int(0)  # noqa: UP018
        if channels == 4:
            rgb_on = 1
        inv_sigma = one / sigma
        inv_gamma = one / gamma
        inv_faces = one / T(n_faces)
        gzp_scale = inv_gamma / far_minus_near
        want_depth = depth_wanted(face, rgb_on, double_sided)
        # (the per-pair values assigned under a branch are scalars: warp merges a vec3 through memory;
        # the sums into g and gt run on every kept pair, adding zeros where a term is off)
        for r in range(ra, rb + 1):
            py = pixel_y(r, height, scale)
            lo, hi = row_span(face, cull, py, c0, c1, dist_mode, width, scale)
            for c in range(lo, hi + 1):
                px = pixel_x(c, width, scale)
                code = int(-1)  # noqa: UP018
                if recorded != 0:
                    code = int(rec_code[rbase + r * rcols + c])
                    if (code & 1) == 0:
                        continue
                pr = pair_terms(face, px, py, thr, inv_sigma, dist_mode, want_depth, 0, code)
                if pr.keep == 0:
                    continue
                if recorded != 0 and want_depth != 0:
                    pr.zp = rec_z[rbase + r * rcols + c]
                wn = pr.wn
                zp = pr.zp
                rem = r * width + c
                pix = b * hw + rem
                o = (b * channels) * hw + rem
                g_alpha = grad_rgba[o + (channels - 1) * hw]
                d = one
                ga = zero
                if dist_mode != HARD_COVERAGE:
                    if recorded != 0:
                        d = rec_d[rbase + r * rcols + c]
                    else:
                        d, omd = sigmoid_pair(pr.a)
                    if alpha_mode == PROD:
                        ga = g_alpha * acc_in[pix] * d  # acc_in = exp(L) (soft prod)
                    elif alpha_mode == SUM:
                        ga = g_alpha * d * (one - d) * inv_faces
                gzp = zero
                gc0 = zero
                gc1 = zero
                gc2 = zero
                if rgb_on != 0 and reaches_rgb(1, zp, face.area, near, far, double_sided) != 0:
                    g_rgb = vec3(grad_rgba[o], grad_rgba[o + hw], grad_rgba[o + 2 * hw])
                    if rgb_mode == SOFTMAX:
                        inv_den = one / den_in[pix]
                        e = wp.exp(((far - zp) / far_minus_near - shift_in[pix]) * inv_gamma)
                        wgt = d * e
                        cf = face_colour(tex, tbase, wn, tex_mode, tex_r)
                        img = vec3(rgba[o], rgba[o + hw], rgba[o + 2 * hw])
                        g_w = wp.dot(g_rgb, cf - img) * inv_den
                        if dist_mode != HARD_COVERAGE:
                            ga += g_w * d * (one - d) * e
                        gzp = -(g_w * wgt) * gzp_scale
                        s = wgt * inv_den
                        gc0 = g_rgb[0] * s
                        gc1 = g_rgb[1] * s
                        gc2 = g_rgb[2] * s
                    elif winner_in[pix] == f:
                        gc0 = g_rgb[0]
                        gc1 = g_rgb[1]
                        gc2 = g_rgb[2]
                gc = vec3(gc0, gc1, gc2)
                gwn0 = zero
                gwn1 = zero
                gwn2 = zero
                if rgb_on == 0:
                    pass  # alpha only: no colour, no texture gradient
                elif tex_mode == VERTEX:
                    gwn0 = gc0 * tex[tbase] + gc1 * tex[tbase + 1] + gc2 * tex[tbase + 2]
                    gwn1 = gc0 * tex[tbase + 3] + gc1 * tex[tbase + 4] + gc2 * tex[tbase + 5]
                    gwn2 = gc0 * tex[tbase + 6] + gc1 * tex[tbase + 7] + gc2 * tex[tbase + 8]
                elif gc0 != zero or gc1 != zero or gc2 != zero:
                    t = gtbase + 3 * texel_of(wn, tex_r)
                    grad_tex[t] = grad_tex[t] + gc0
                    grad_tex[t + 1] = grad_tex[t + 1] + gc1
                    grad_tex[t + 2] = grad_tex[t + 2] + gc2
                gt0 += wn[0] * gc
                gt1 += wn[1] * gc
                gt2 += wn[2] * gc
                gx0, gy0, gz0, gx1, gy1, gz1, gx2, gy2, gz2 = geom_bwd(
                    face, pr, px, py, inv_sigma, dist_mode, ga, gzp, gwn0, gwn1, gwn2
                )
                g0 += vec3(gx0, gy0, gz0)
                g1 += vec3(gx1, gy1, gz1)
                g2 += vec3(gx2, gy2, gz2)
        for k in range(3):
            grad_fv[gbase + k] = grad_fv[gbase + k] + g0[k]
            grad_fv[gbase + 3 + k] = grad_fv[gbase + 3 + k] + g1[k]
            grad_fv[gbase + 6 + k] = grad_fv[gbase + 6 + k] + g2[k]
        if rgb_on != 0 and tex_mode == VERTEX:
            for k in range(3):
                grad_tex[gtbase + k] = grad_tex[gtbase + k] + gt0[k]
                grad_tex[gtbase + 3 + k] = grad_tex[gtbase + 3 + k] + gt1[k]
                grad_tex[gtbase + 6 + k] = grad_tex[gtbase + 6 + k] + gt2[k]

    @wp.kernel(enable_backward=False)
    def band_sum(
        partial: wp.array(dtype=T),
        band_slots: wp.array(dtype=wp.int32),
        ranges: wp.array(dtype=wp.int32),
        rows_per_thread: int,
        width: int,
        out: wp.array(dtype=T),
    ):
        """out[bf * width + k] = sum over the bands j of face bf, in order j = 0, 1, ..., of
        partial[(band_slots[bf] + j) * width + k]: the banded backward's per-face sums in a fixed
        order (so run to run bit-identical). A face's bands are those of its pixel rows r0..r1
        (``ranges``), ``rows_per_thread`` each, as in ``backward``."""
        i = wp.tid()
        bf = i // width
        k = i - bf * width
        n = (int(ranges[4 * bf + 3]) - int(ranges[4 * bf + 2])) // rows_per_thread + 1
        first = int(band_slots[bf])
        s = zero
        for j in range(n):
            s = s + partial[(first + j) * width + k]
        out[i] = s

    return {"forward": forward, "forward_tiles": forward_tiles, "backward": backward, "face_setup": face_setup,
            "tile_entries": tile_entries, "tile_place": tile_place, "band_sum": band_sum, "vec3": vec3}  # fmt: skip


# Both scalar types are built at import, always in the same order: warp hashes a module over all of
# its kernels, so building one type later would change the hash and compile the module a second time.
_KERNELS = {wp.float32: _build_kernels(wp.float32), wp.float64: _build_kernels(wp.float64)}


def kernels(scalar_type) -> dict:
    """{"forward", "forward_tiles", "backward", "face_setup", "tile_entries", "tile_place", "band_sum", "vec3"} for
    ``wp.float32`` or ``wp.float64``."""
    return _KERNELS[scalar_type]
