"""Procedural animals shipped with the project (no files needed): a flapping bird, a walking quadruped.

Every part is a closed "loft": rings of ``RING`` vertices around a centreline, with one pole
vertex at each end, faces counter-clockwise seen from outside. The animal is the union of its
(overlapping) parts, so the mesh is a part-union: each part watertight, consistent outward
winding, positive signed volume. The vertex and face counts do not depend on the seed (only
proportions, colours and poses do), so one keypoint table serves every seed; the keypoint
vertices are chosen structurally here (e.g. the beak's tip pole) and recorded in
``mesh.meta["keypoints"]`` as well as in ``keypoints.json``.

Frame: +y up, head toward +z, the animal's left side toward +x. Units: body length ~ 1.
Animation: one full cycle over ``num_frames`` frames (so clips loop seamlessly).
"""

from __future__ import annotations

import colorsys

import numpy as np

from vmr.data.assets import finish_mesh
from vmr.data.types import AnimatedMesh

#: Vertices per loft ring. 16 keeps a bird at ~1.3k vertices (a cheap rasteriser test case)
#: while the silhouettes stay round at 256-pixel renders.
RING = 16


def _frames_along(centres: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangent T, normal A (toward ``ref``), binormal B = T x A for each centreline point."""
    t = np.gradient(centres, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.broadcast_to(np.asarray(ref, dtype=np.float64), centres.shape)
    a = ref - (ref * t).sum(1, keepdims=True) * t
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(t, a)
    return t, a, b


def loft(centres, ra, rb, ref=(0.0, 1.0, 0.0), tip0=None, tip1=None, ring: int = RING):
    """Closed tube around a centreline.

    Args:
        centres: (N, 3) centreline points (N >= 2).
        ra, rb: (N,) radii along A (the direction of ``ref`` projected off the tangent) and B = T x A.
        tip0, tip1: end pole positions (default: centres extended by a quarter of the end radius).
        ring: vertices per ring.

    Returns:
        vertices (N * ring + 2, 3): ring i vertex k at index 1 + i * ring + k (k = 0 points along A),
        pole 0 at index 0, pole 1 at the last index; faces (F, 3) int64 CCW-outward.
    """
    c = np.asarray(centres, dtype=np.float64)
    n = len(c)
    ra = np.broadcast_to(np.asarray(ra, dtype=np.float64), (n,))
    rb = np.broadcast_to(np.asarray(rb, dtype=np.float64), (n,))
    t, a, b = _frames_along(c, ref)
    phi = 2 * np.pi * np.arange(ring) / ring
    rings = (
        c[:, None, :]
        + (ra[:, None, None] * np.cos(phi)[None, :, None]) * a[:, None, :]
        + (rb[:, None, None] * np.sin(phi)[None, :, None]) * b[:, None, :]
    )
    p0 = np.asarray(tip0, dtype=np.float64) if tip0 is not None else c[0] - t[0] * 0.25 * min(ra[0], rb[0])
    p1 = np.asarray(tip1, dtype=np.float64) if tip1 is not None else c[-1] + t[-1] * 0.25 * min(ra[-1], rb[-1])
    verts = np.concatenate([p0[None], rings.reshape(-1, 3), p1[None]])
    faces = []
    k = np.arange(ring)
    k1 = (k + 1) % ring
    for i in range(n - 1):
        i00, i01 = 1 + i * ring + k, 1 + i * ring + k1
        i10, i11 = 1 + (i + 1) * ring + k, 1 + (i + 1) * ring + k1
        faces += [np.stack([i00, i01, i11], 1), np.stack([i00, i11, i10], 1)]
    last = len(verts) - 1
    faces.append(np.stack([np.zeros(ring, dtype=np.int64), 1 + k1, 1 + k], 1))
    faces.append(np.stack([np.full(ring, last), 1 + (n - 1) * ring + k, 1 + (n - 1) * ring + k1], 1))
    return verts, np.concatenate(faces).astype(np.int64)


def ring_index(i: int, k: int, ring: int = RING) -> int:
    """Local index of ring i, vertex k in a :func:`loft`."""
    return 1 + i * ring + (k % ring)


def ring_values(values, pole0=None, pole1=None, ring: int = RING) -> np.ndarray:
    """Per-vertex values of a :func:`loft` from its (N, ...) per-ring ``values``: (N * ring + 2, ...),
    in the loft's vertex order; the poles take the end rings' values unless ``pole0`` / ``pole1`` is given."""
    v = np.asarray(values, dtype=np.float64)
    p0 = v[:1] if pole0 is None else np.full((1,) + v.shape[1:], pole0, dtype=np.float64)
    p1 = v[-1:] if pole1 is None else np.full((1,) + v.shape[1:], pole1, dtype=np.float64)
    return np.concatenate([p0, v.repeat(ring, 0), p1])


def _along(p0, p1, n: int) -> np.ndarray:
    """(n, 3) points evenly spaced from ``p0`` to ``p1`` (both included)."""
    u = np.linspace(0, 1, n)[:, None]
    return np.asarray(p0, dtype=np.float64) * (1 - u) + np.asarray(p1, dtype=np.float64) * u


class _Builder:
    """Accumulates parts: vertices, faces, colours, part label, a per-vertex scalar parameter."""

    def __init__(self):
        self.v, self.f, self.c, self.part, self.param = [], [], [], [], []
        self.offset = {}
        self.n = 0

    def add(self, name, verts, faces, colors, param=None):
        self.offset[name] = self.n
        self.v.append(verts)
        self.f.append(faces + self.n)
        self.c.append(np.broadcast_to(np.asarray(colors, dtype=np.float64), verts.shape).copy())
        self.part.append(np.full(len(verts), len(self.offset) - 1))
        self.param.append(np.zeros(len(verts)) if param is None else np.asarray(param, dtype=np.float64))
        self.n += len(verts)

    def build(self):
        return (
            np.concatenate(self.v),
            np.concatenate(self.f),
            np.clip(np.concatenate(self.c), 0, 1),
            np.concatenate(self.part),
            np.concatenate(self.param),
            list(self.offset),
        )


def _hsv(h, s, v):
    return np.array(colorsys.hsv_to_rgb(h % 1.0, np.clip(s, 0, 1), np.clip(v, 0, 1)))


def _rot(axis: str, ang: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about a coordinate axis by per-vertex angles (radians)."""
    c, s = np.cos(ang), np.sin(ang)
    o, z = np.ones_like(ang), np.zeros_like(ang)
    if axis == "x":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), [0, 1], [-2, -1])


def _rotate(p: np.ndarray, pivot, axis: str, ang) -> np.ndarray:
    ang = np.broadcast_to(np.asarray(ang, dtype=np.float64), (len(p),))
    return np.einsum("nij,nj->ni", _rot(axis, ang), p - pivot) + pivot


def _check_num_frames(num_frames) -> None:
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1; got {num_frames}")


def _add_eye(B: _Builder, name: str, centre, r: float, side: int, n: int, color) -> np.ndarray:
    """A small sphere of radius ``r`` lofted along +-x (``side``), so its last (outer) pole faces
    outward: the eye keypoint. Adds it to ``B``; returns its vertices."""
    u = np.linspace(0, 1, n)
    cl = np.asarray(centre, dtype=np.float64)[None] + np.outer(u - 0.5, [side * 1.6 * r, 0, 0])
    pr = r * np.sin(np.pi * (0.08 + 0.84 * u))
    ve, fe = loft(cl, pr, pr, ref=(0, 1, 0))
    B.add(name, ve, fe, color)
    return ve


def _finish(kind: str, seed: int, P: dict, kp: dict, part, names, rest, faces, colors, nf: int, pose,
            name: str | None = None):
    """The AnimatedMesh of a procedural animal (category ``kind``, topology ``procedural_<kind>``,
    named ``procedural_<name or kind>_<seed>``)."""
    meta = {"seed": seed, "keypoints": {k: int(i) for k, i in kp.items()}, "part": part, "part_names": names,
            "params": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in P.items()}}  # fmt: skip
    return finish_mesh("procedural", "procedural", rest, faces, name=f"procedural_{name or kind}_{seed}", category=kind,
                       topology=f"procedural_{kind}", num_frames=nf, frame_fn=pose,
                       vertex_colors=colors.astype(np.float32), fps=24.0, meta=meta)  # fmt: skip


# --------------------------------------------------------------------------------------------
# bird


def _bird_parts(rng: np.random.Generator):
    """Random proportions and colours of a bird."""
    p = dict(
        body_len=rng.uniform(0.45, 0.6),
        body_w=rng.uniform(0.17, 0.24),
        body_h=rng.uniform(0.19, 0.26),
        head_r=rng.uniform(0.1, 0.14),
        neck_len=rng.uniform(0.08, 0.2),
        beak_len=rng.uniform(0.1, 0.26),
        beak_r=rng.uniform(0.025, 0.045),
        beak_droop=rng.uniform(-0.02, 0.12),
        span=rng.uniform(0.55, 0.9),
        chord=rng.uniform(0.13, 0.2),
        sweep=rng.uniform(0.05, 0.22),
        tail_len=rng.uniform(0.2, 0.4),
        tail_w=rng.uniform(0.08, 0.17),
        leg_len=rng.uniform(0.08, 0.22),
        flap_amp=rng.uniform(0.7, 1.05),
        head_turn=rng.uniform(0.35, 0.7),
    )
    hue = rng.uniform(0, 1)
    p["c_body"] = _hsv(hue, rng.uniform(0.35, 0.9), rng.uniform(0.35, 0.85))
    p["c_belly"] = _hsv(hue + rng.uniform(-0.08, 0.08), rng.uniform(0.05, 0.35), rng.uniform(0.8, 0.97))
    p["c_wing"] = _hsv(hue + rng.uniform(-0.15, 0.15), rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.6))
    p["c_head"] = (
        p["c_body"] if rng.uniform() < 0.5 else _hsv(rng.uniform(0, 1), rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.9))
    )
    p["c_beak"] = _hsv(rng.uniform(0.06, 0.15), rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.0))
    p["c_leg"] = _hsv(rng.uniform(0.03, 0.12), rng.uniform(0.3, 0.8), rng.uniform(0.4, 0.8))
    p["c_eye"] = np.array([0.03, 0.03, 0.03])
    return p


def _wader_parts(rng: np.random.Generator) -> dict:
    """What makes a bird a wader in flight (flamingo, heron, stork, crane): a long neck held forward
    and sagging a little, long legs trailing behind the tail, broad wings, a beak that may bend down;
    plumage white, pink, grey or pied, legs pink, red, black or yellow. Drawn after
    :func:`_bird_parts`, so the proportions it does not set stay those of the same seed's draw."""
    p = dict(
        neck_len=rng.uniform(0.3, 0.55),
        neck_rise=rng.uniform(0.05, 0.35),
        neck_sag=rng.uniform(0.0, 0.12),
        leg_len=rng.uniform(0.35, 0.65),
        beak_len=rng.uniform(0.12, 0.3),
        beak_droop=rng.uniform(0.0, 0.45),
        span=rng.uniform(0.75, 1.1),
        head_r=rng.uniform(0.07, 0.1),
        head_turn=rng.uniform(0.1, 0.25),
    )
    plumage = ((0.0, 0.0, 0.93), (0.97, 0.45, 0.95), (0.6, 0.06, 0.62), (0.08, 0.1, 0.88))
    h, sat, val = plumage[int(rng.integers(len(plumage)))]
    p["c_body"] = _hsv(h, sat * rng.uniform(0.7, 1.2), val * rng.uniform(0.9, 1.0))
    p["c_belly"] = p["c_body"]
    p["c_head"] = p["c_body"]
    p["c_wing"] = p["c_body"] * rng.uniform(0.85, 1.0) if rng.uniform() < 0.5 else _hsv(0.0, 0.0, rng.uniform(0.05, 0.2))
    p["c_beak"] = _hsv(rng.uniform(0.0, 0.14), rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.95))
    legs = ((0.97, 0.5, 0.85), (0.0, 0.8, 0.7), (0.0, 0.0, 0.12), (0.13, 0.8, 0.85))
    p["c_leg"] = _hsv(*legs[int(rng.integers(len(legs)))])
    return p


BIRD_SEGMENTS = dict(body=14, neck=5, head=10, beak=6, wing=12, tail=7, leg=5, foot=5, eye=5)


def procedural_bird(seed: int = 0, num_frames: int = 48, wader: bool = False) -> AnimatedMesh:
    """A parametric articulated bird: ellipsoid body, neck, head, beak, eyes, fan tail, two
    wings that flap (bending more toward the tips), a head that turns, legs and feet.

    Args:
        seed: random proportions and colours (the topology is the same for every seed).
        num_frames: frames of one flap / head-turn cycle (loops).
        wader: the long-necked, long-legged build of :func:`_wader_parts` (``procedural/wader@N``),
            the same topology and keypoint vertices as the other birds.

    Returns:
        AnimatedMesh(category="bird", topology="procedural_bird") with per-vertex colours,
        ``meta["keypoints"]`` (name -> vertex index, the bird keypoint list) and
        ``meta["part"]`` (V,) int part label with ``meta["part_names"]``.
    """
    _check_num_frames(num_frames)
    rng = np.random.default_rng(seed)
    P = _bird_parts(rng)
    if wader:
        P.update(_wader_parts(rng))
    S = BIRD_SEGMENTS
    bl, bw, bh = P["body_len"], P["body_w"], P["body_h"]
    B = _Builder()

    # body: along +z (tail -> chest), egg-shaped (fuller at the chest)
    u = np.linspace(0, 1, S["body"])
    z = (u - 0.5) * bl
    prof = np.sin(np.pi * (0.04 + 0.92 * u)) ** 0.8 * (0.75 + 0.25 * u)
    body_c = np.stack([np.zeros_like(z), 0.02 * np.sin(np.pi * u), z], 1)
    vb, fb = loft(body_c, bh * prof, bw * prof, ref=(0, 1, 0))
    belly = np.clip(-(vb[:, 1]) / bh * 1.4 + 0.3, 0, 1)[:, None]
    B.add("body", vb, fb, (1 - belly) * P["c_body"] + belly * P["c_belly"])

    # neck and head
    neck_base = np.array([0.0, 0.35 * bh, 0.36 * bl])
    un = np.linspace(0, 1, S["neck"])
    if wader:  # held forward, sagging; ring vertex 2q (-A) stays the back of the neck with A down
        head_c = neck_base + np.array([0.0, P["neck_rise"] * P["neck_len"] + 0.2 * P["head_r"], 0.06 + P["neck_len"]])
        rn = (0.4 * bw) * (1 - un) + 0.5 * P["head_r"] * un
        neck_ref = (0, -1, 0)
    else:
        head_c = neck_base + np.array([0.0, P["neck_len"] + 0.35 * P["head_r"], 0.06 + 0.5 * P["neck_len"]])
        rn = (0.55 * bw) * (1 - un) + 0.7 * P["head_r"] * un
        neck_ref = (0, 0, 1)
    neck_c = _along(neck_base, head_c, S["neck"])
    if wader:
        neck_c[:, 1] -= P["neck_sag"] * np.sin(np.pi * un)
    vn, fn = loft(neck_c, rn, rn, ref=neck_ref)
    B.add("neck", vn, fn, P["c_head"] * 0.6 + P["c_body"] * 0.4, param=ring_values(un, 0, 1))

    hr = P["head_r"]
    uh = np.linspace(0, 1, S["head"])
    hz = head_c[2] + (uh - 0.45) * 2.1 * hr
    hprof = np.sin(np.pi * (0.03 + 0.94 * uh)) ** 0.9
    head_cl = np.stack([np.zeros_like(hz), head_c[1] + 0.1 * hr * np.sin(np.pi * uh), hz], 1)
    vh, fh = loft(head_cl, hr * hprof, 0.92 * hr * hprof, ref=(0, 1, 0))
    B.add("head", vh, fh, P["c_head"])

    # beak: a cone out of the head front, drooping by beak_droop at the tip
    beak_root = np.array([0.0, head_c[1] - 0.15 * hr, head_c[2] + 0.85 * hr])
    ub = np.linspace(0, 1, S["beak"])
    beak_c = beak_root + np.stack([np.zeros_like(ub), -P["beak_droop"] * P["beak_len"] * ub**2, P["beak_len"] * ub], 1)
    rbk = P["beak_r"] * (1 - 0.92 * ub)
    beak_tip = beak_c[-1] + np.array([0.0, -P["beak_droop"] * 0.1 * P["beak_len"], 0.03 * P["beak_len"]])
    vk, fk = loft(beak_c, 0.8 * rbk, rbk, ref=(0, 1, 0), tip0=beak_root - np.array([0, 0, 0.3 * hr]), tip1=beak_tip)
    B.add("beak", vk, fk, P["c_beak"])

    # eyes: small spheres on the head sides, slightly forward and up
    for side, nm in ((1, "left_eye"), (-1, "right_eye")):
        ve = _add_eye(B, nm, head_c + np.array([side * 0.78 * hr, 0.25 * hr, 0.4 * hr]), 0.22 * hr, side, S["eye"],
                      P["c_eye"])  # fmt: skip

    # wings: lofted along +-x from the shoulders; thin in y, chord in z, swept back, round tip
    span, chord = P["span"], P["chord"]
    uw = np.linspace(0, 1, S["wing"])
    for side, nm in ((1, "left_wing"), (-1, "right_wing")):
        sh = np.array([side * 0.55 * bw, 0.45 * bh, 0.08 * bl])
        cl = sh + np.stack([side * span * uw, 0.03 * np.sin(np.pi * uw), -P["sweep"] * uw**1.5 - 0.25 * chord * uw], 1)
        cw = chord * (1 - 0.55 * uw) * np.sqrt(np.clip(1 - uw**6, 0.02, 1))
        th = 0.022 + 0.025 * (1 - uw)
        tip = cl[-1] + np.array([side * 0.06 * span, 0.0, -0.06 * chord])
        vw, fw = loft(cl, th, cw, ref=(0, 1, 0), tip0=sh - np.array([side * 0.05, 0, 0]), tip1=tip)
        s_par = ring_values(uw, 0.0, 1.08)
        shade = (0.85 + 0.15 * (1 - s_par))[:, None]
        tipdark = np.clip((s_par - 0.7) / 0.3, 0, 1)[:, None] * 0.45
        col = P["c_wing"] * shade * (1 - tipdark)
        B.add(nm, vw, fw, col, param=s_par)
        B.offset[nm + "_shoulder"] = sh  # pivot (not a vertex offset)

    # tail: a flat fan behind the body
    tail_root = np.array([0.0, 0.2 * bh, -0.38 * bl])
    ut = np.linspace(0, 1, S["tail"])
    tl = P["tail_len"]
    tail_c = tail_root + np.stack([np.zeros_like(ut), 0.15 * tl * ut, -tl * ut], 1)
    tw = P["tail_w"] * (0.35 + 0.65 * ut) * np.sqrt(np.clip(1 - ut**8, 0.05, 1))
    vt, ft = loft(tail_c, 0.02 + 0.02 * (1 - ut), tw, ref=(0, 1, 0), tip1=tail_c[-1] + np.array([0, 0.0, -0.03 * tl]))
    B.add("tail", vt, ft, P["c_wing"] * 0.8)

    # legs + feet (tucked slightly backward, as in flight)
    for side, nm in ((1, "left"), (-1, "right")):
        hip = np.array([side * 0.35 * bw, -0.55 * bh, -0.05 * bl])
        ul = np.linspace(0, 1, S["leg"])
        down, back, toe = (0.3, 0.95, -1.0) if wader else (1.0, 0.4, 1.0)  # a wader's legs trail, toes back
        lc = hip + np.stack([np.zeros_like(ul), -down * P["leg_len"] * ul, -back * P["leg_len"] * ul], 1)
        vl, fl = loft(lc, 0.018 + 0.012 * (1 - ul), 0.018 + 0.012 * (1 - ul), ref=(0, 0, 1) if not wader else (0, 1, 0))
        B.add(nm + "_leg", vl, fl, P["c_leg"])
        ankle = lc[-1]
        uf = np.linspace(0, 1, S["foot"])
        fc = ankle + np.stack([np.zeros_like(uf), -0.01 * uf, toe * 0.09 * uf], 1) - np.array([0, 0, toe * 0.02])
        rf = 0.022 * np.sin(np.pi * (0.1 + 0.8 * uf)) + 0.004
        vf, ff = loft(fc, 0.6 * rf, 1.4 * rf, ref=(0, 1, 0))
        B.add(nm + "_foot", vf, ff, P["c_leg"] * 0.8)

    verts, faces, colors, part, param, names = B.build()
    off = B.offset
    verts = verts.astype(np.float64)

    # keypoints, chosen structurally (indices do not depend on the seed)
    nb, nh = S["body"], S["head"]
    q = RING // 4  # ring vertex k: 0 -> +A (up for ref y), 2q -> -A (down), q -> B, 3q -> -B
    kp = {
        "beak": off["beak"] + len(vk) - 1,  # tip pole
        "left_eye": off["left_eye"] + len(ve) - 1,  # outer pole (the eye loft runs outward)
        "right_eye": off["right_eye"] + len(ve) - 1,
        "crown": off["head"] + ring_index(nh // 2, 0),  # top of the head ring
        "neck": off["neck"] + ring_index(S["neck"] // 2, 2 * q),  # back of the neck (-A, A ~ +z)
        "back": off["body"] + ring_index(nb // 2, 0),
        "belly": off["body"] + ring_index(nb // 2, 2 * q),
        "left_wing_mid": off["left_wing"] + ring_index(S["wing"] // 2, 3 * q),  # leading edge (+z)
        "right_wing_mid": off["right_wing"] + ring_index(S["wing"] // 2, q),
        "left_wing_tip": off["left_wing"] + len(vw) - 1,
        "right_wing_tip": off["right_wing"] + len(vw) - 1,
        "tail": off["tail"] + len(vt) - 1,
        "left_foot": off["left_foot"] + len(vf) - 1,
        "right_foot": off["right_foot"] + len(vf) - 1,
    }

    pid = {n: i for i, n in enumerate(names)}
    head_mask = np.isin(part, [pid[n] for n in ("head", "beak", "left_eye", "right_eye")])
    neck_mask = part == pid["neck"]
    wing_masks = [
        (part == pid["left_wing"], 1, off["left_wing_shoulder"]),
        (part == pid["right_wing"], -1, off["right_wing_shoulder"]),
    ]
    rest = verts.copy()
    amp, turn = P["flap_amp"], P["head_turn"]
    nf = int(num_frames)

    def pose(t: float) -> np.ndarray:
        ph = 2 * np.pi * (t / nf)
        v = rest.copy()
        flap = amp * np.sin(ph)  # > 0: wings up
        for m, side, sh in wing_masks:
            s = param[m]
            ang = flap * (0.55 + 0.45 * s) + 0.35 * amp * np.sin(ph - 0.9) * s**2  # tip lags
            v[m] = _rotate(rest[m], sh, "z", side * ang)
            # a little twist about the span axis (leading edge down on the downstroke)
            v[m] = _rotate(v[m], sh, "x", -0.15 * np.cos(ph) * s)
        yaw = turn * np.sin(ph + 0.5)
        pitch = 0.12 * np.sin(2 * ph)
        pivot = neck_base
        w = param[neck_mask]
        v[neck_mask] = _rotate(_rotate(rest[neck_mask], pivot, "x", pitch * w), pivot, "y", yaw * w)
        v[head_mask] = _rotate(_rotate(rest[head_mask], pivot, "x", pitch), pivot, "y", yaw)
        v[:, 1] -= 0.04 * np.sin(ph)  # body bobs opposite to the wings
        return v.astype(np.float32)

    return _finish("bird", seed, P, kp, part, names, rest, faces, colors, nf, pose, name="wader" if wader else None)


def procedural_wader(seed: int = 0, num_frames: int = 48) -> AnimatedMesh:
    """The procedural bird's wader build (:func:`procedural_bird` with ``wader=True``): category
    "bird", topology "procedural_bird", so the bird keypoint table serves it."""
    return procedural_bird(seed, num_frames, wader=True)


# --------------------------------------------------------------------------------------------
# quadruped

#: Real coat colours, (hue, saturation, value) ranges: bay / brown, chestnut, tan / fawn, grey,
#: black, white / cream, pink (pig).
COATS = (
    ((0.05, 0.08), (0.55, 0.8), (0.3, 0.5)),
    ((0.04, 0.07), (0.6, 0.85), (0.5, 0.7)),
    ((0.08, 0.11), (0.35, 0.6), (0.65, 0.85)),
    ((0.0, 1.0), (0.0, 0.07), (0.45, 0.7)),
    ((0.0, 1.0), (0.0, 0.15), (0.07, 0.16)),
    ((0.09, 0.12), (0.04, 0.16), (0.85, 0.95)),
    ((0.97, 1.02), (0.25, 0.4), (0.8, 0.9)),
)
_CREAM = np.array([0.93, 0.88, 0.78])
_GOLDEN = 0.6180339887498949  # seeds k * golden (mod 1) spread evenly over [0, 1)


def _quadruped_parts(seed: int, rng: np.random.Generator):
    """Random proportions and colours of a quadruped.

    ``leg_u`` (0: short legs, dog / pig; 1: long, horse / deer) is the golden-ratio sequence of
    the seed (plus a little noise), so any few consecutive seeds span short to long legs; the
    neck, girth and feet follow it loosely (long-legged animals: longer, raised necks, hooves).
    """
    leg_u = float(np.clip((seed * _GOLDEN) % 1.0 + rng.uniform(-0.04, 0.04), 0, 1))
    neck_u = float(np.clip(0.6 * leg_u + 0.4 * rng.uniform(), 0, 1))
    bl = rng.uniform(0.85, 1.0)
    bh = bl * rng.uniform(0.16, 0.23) * (1.15 - 0.25 * leg_u)
    p = dict(
        leg_u=leg_u,
        body_len=bl,
        body_h=bh,
        body_w=bh * rng.uniform(0.78, 1.02),
        leg_len=bl * (0.3 + 0.68 * leg_u),
        leg_r=bh * rng.uniform(0.2, 0.34),
        neck_len=bl * (0.14 + 0.56 * neck_u**1.4),
        neck_angle=np.radians(12 + 58 * float(np.clip(neck_u + rng.uniform(-0.15, 0.15), 0, 1))),
        head_r=bl * rng.uniform(0.075, 0.11) * (1.12 - 0.2 * leg_u),
        head_pitch=rng.uniform(0.2, 0.45) + 0.45 * neck_u,
        snout_len=rng.uniform(0.35, 1.5),
        snout_r=rng.uniform(0.5, 0.72),
        ear_len=rng.uniform(0.45, 1.25),
        ear_w=rng.uniform(0.3, 0.6),
        ear_spread=rng.uniform(0.25, 1.0) if rng.uniform() < 0.8 else rng.uniform(1.6, 2.1),  # upright or floppy
        tail_len=bl * rng.uniform(0.06, 0.7),
        tail_r=bl * rng.uniform(0.012, 0.035),
        tail_bush=rng.uniform(0, 1) ** 2,
        tail_lift=rng.uniform(-0.5, 0.6),
        tail_bend=rng.uniform(0.3, 1.8),
        paw=float(np.clip(1.1 - 1.3 * leg_u + rng.uniform(-0.2, 0.2), 0, 1)),
        stride=rng.uniform(0.26, 0.4),
        knee_flex=rng.uniform(0.6, 1.0),
        nod=rng.uniform(0.04, 0.1),
        tail_sway=rng.uniform(0.15, 0.4),
    )
    (h0, h1), (s0, s1), (v0, v1) = COATS[int(rng.integers(len(COATS)))]
    base = _hsv(rng.uniform(h0, h1), rng.uniform(s0, s1), rng.uniform(v0, v1))
    p["c_body"] = base
    p["c_belly"] = base + rng.uniform(0.3, 0.75) * (_CREAM - base)
    p["c_leg"] = base * rng.uniform(0.45, 0.8)
    p["c_hoof"] = _hsv(rng.uniform(0.05, 0.1), rng.uniform(0.2, 0.5), rng.uniform(0.08, 0.22))
    p["c_nose"] = base * rng.uniform(0.35, 0.6) if rng.uniform() < 0.7 else _hsv(0.98, 0.35, 0.75)
    p["c_eye"] = np.array([0.03, 0.03, 0.03])
    # optional patches (pinto / piebald): a few blobs (centre as body fractions, radius) of another colour
    n_patch = int(rng.integers(3, 6)) if rng.uniform() < 0.35 else 0
    p["patches"] = [[rng.uniform(-0.5, 0.5), rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 0.22)] for _ in range(n_patch)]
    p["c_patch"] = (_hsv(0.1, 0.08, 0.93) if base.mean() < 0.55 else _hsv(rng.uniform(0.04, 0.08), 0.5, 0.2))
    return p


QUADRUPED_SEGMENTS = dict(body=16, neck=6, head=10, snout=6, ear=6, eye=5, tail=10, upper=6, lower=6, hoof=5)
#: Legs: name, side (+1 left), front (True) or back; diagonal pairs (left front + right back) step together.
LEGS = (("left_front", 1, True), ("right_front", -1, True), ("left_back", 1, False), ("right_back", -1, False))


def _capsule(p0, p1, r, aspect: float = 1.0, ref=(1.0, 0.0, 0.0)):
    """A :func:`loft` from ``p0`` to ``p1`` with radii ``r`` (N - 2 rings, evenly spaced) and round
    ends: one more ring half a radius beyond each end and the poles a radius beyond, so segments
    meeting at a joint overlap in a ball there however the joint bends. ``aspect``: ra / rb."""
    p0, p1, r = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64), np.asarray(r, dtype=np.float64)
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    c = np.concatenate([[p0 - 0.5 * r[0] * t], _along(p0, p1, len(r)), [p1 + 0.5 * r[-1] * t]])
    rr = np.concatenate([[0.87 * r[0]], r, [0.87 * r[-1]]])
    return loft(c, aspect * rr, rr, ref=ref, tip0=p0 - r[0] * t, tip1=p1 + r[-1] * t)


def _down(a: float) -> np.ndarray:
    """Unit vector pointing down, swung forward (+z) by ``a`` radians."""
    return np.array([0.0, -np.cos(a), np.sin(a)])


def procedural_quadruped(seed: int = 0, num_frames: int = 48) -> AnimatedMesh:
    """A parametric articulated quadruped: barrel body (deeper at the chest), neck, head, snout,
    ears, eyes, tail, four legs of an upper and a lower segment (knee / hock) and a hoof or paw;
    it walks (diagonal pairs), the body bobs and rolls, the head nods and the tail sways.

    The seed spans dogs and pigs (legs ~0.3 of the body length, short horizontal necks) to horses,
    deer and giraffe-ish animals (legs ~1, long raised necks), with real coat colours.

    Args:
        seed: random proportions and colours (the topology is the same for every seed).
        num_frames: frames of one walk cycle (loops).

    Returns:
        AnimatedMesh(category="quadruped", topology="procedural_quadruped"), standing on y = 0,
        with per-vertex colours, ``meta["keypoints"]`` (the quadruped keypoint list), ``meta["part"]``
        / ``meta["part_names"]``, ``meta["params"]`` and ``meta["seed"]``.
    """
    _check_num_frames(num_frames)
    rng = np.random.default_rng(seed)
    P = _quadruped_parts(seed, rng)
    S = QUADRUPED_SEGMENTS
    bl, bw, bh, ll, lr = P["body_len"], P["body_w"], P["body_h"], P["leg_len"], P["leg_r"]
    X = (1.0, 0.0, 0.0)  # loft reference of the parts in the sagittal plane (their tangents stay _|_ x)
    B = _Builder()
    pivots = {}

    # body: along +z (rump -> chest); the shoulder / hip joints sit 0.35 bh below its axis, ll above the ground
    yb = ll + 0.35 * bh
    u = np.linspace(0, 1, S["body"])
    chest = np.exp(-(((u - 0.72) / 0.2) ** 2))
    end = np.sin(np.pi * (0.03 + 0.94 * u)) ** 0.45
    body_c = np.stack([np.zeros_like(u), yb - 0.1 * bh * chest + 0.05 * bh * np.sin(np.pi * u), (u - 0.5) * bl], 1)
    ra_body = bh * end * (0.92 + 0.22 * chest)
    vb, fb = loft(body_c, ra_body, bw * end * (0.94 + 0.08 * chest), ref=(0, 1, 0))
    depth = (ring_values(body_c)[:, 1] - vb[:, 1]) / np.maximum(ring_values(ra_body), 1e-6)  # 1 at the ring's bottom
    belly = np.clip(depth * 1.6 - 0.5, 0, 1)[:, None]
    B.add("body", vb, fb, (1 - belly) * P["c_body"] + belly * P["c_belly"])

    # neck: from the top of the chest, raised by neck_angle
    th = P["neck_angle"]
    ndir, nup = np.array([0.0, np.sin(th), np.cos(th)]), np.array([0.0, np.cos(th), -np.sin(th)])
    neck_base = np.array([0.0, yb + 0.15 * bh, 0.28 * bl])  # inside the chest, so no rim shows
    poll = neck_base + P["neck_len"] * ndir
    hr = P["head_r"]
    un = np.linspace(0, 1, S["neck"])
    neck_c = _along(neck_base, poll, S["neck"]) + np.outer(0.06 * P["neck_len"] * np.sin(np.pi * un), nup)
    rn = 0.52 * bh * (1 - un) ** 1.3 + 0.8 * hr * (1 - (1 - un) ** 1.3)
    vn, fn = loft(neck_c, 0.85 * rn, rn, ref=X)
    throat = np.clip(((vn - ring_values(neck_c)) @ -nup) / rn.max() * 1.5 - 0.3, 0, 1)[:, None]
    B.add("neck", vn, fn, (1 - throat) * P["c_body"] + throat * P["c_belly"], param=ring_values(un, 0, 1))

    # head: an egg along d (forward, pitched down), behind it the poll on the neck top
    ph_ = P["head_pitch"]
    d, hup = np.array([0.0, -np.sin(ph_), np.cos(ph_)]), np.array([0.0, np.cos(ph_), np.sin(ph_)])
    hl = 2.3 * hr
    head_c = poll + d * 0.3 * hl + hup * 0.15 * hr
    uh = np.linspace(0, 1, S["head"])
    hprof = np.sin(np.pi * (0.03 + 0.94 * uh)) ** 0.7
    vh, fh = loft(_along(head_c - 0.5 * hl * d, head_c + 0.5 * hl * d, S["head"]), 0.82 * hr * hprof * (1 - 0.2 * uh),
                  hr * hprof * (1 - 0.15 * uh), ref=X)  # fmt: skip
    B.add("head", vh, fh, P["c_body"])

    # snout / muzzle: a blunt tube out of the head front, a little below its axis; the tip pole is the nose
    sl, sr = P["snout_len"] * hr, P["snout_r"] * hr
    us = np.linspace(0, 1, S["snout"])
    s0, s1 = head_c + 0.15 * hl * d - 0.2 * hr * hup, head_c + (0.45 * hl + sl) * d - 0.3 * hr * hup
    sprof = 1 - 0.2 * us - 0.4 * np.clip((us - 0.7) / 0.3, 0, 1) ** 2
    nose = s1 + d * 0.3 * sr * sprof[-1]
    vs, fs = loft(_along(s0, s1, S["snout"]), 0.85 * sr * sprof, sr * sprof, ref=X, tip1=nose)
    tipw = np.clip((ring_values(us, 0, 1.2) - 0.6) / 0.4, 0, 1)[:, None] ** 2
    B.add("snout", vs, fs, (1 - tipw) * P["c_body"] + tipw * P["c_nose"])

    # eyes: on the head sides, forward and up
    for side, nm in ((1, "left_eye"), (-1, "right_eye")):
        ve = _add_eye(B, nm, head_c + 0.12 * hl * d + 0.3 * hr * hup + np.array([side * 0.68 * hr, 0, 0]), 0.17 * hr,
                      side, S["eye"], P["c_eye"])  # fmt: skip

    # ears: flat leaves on the back of the head, up and out (or floppy: out and down); the tip pole is the keypoint
    el, ew, spread = P["ear_len"] * hr, P["ear_w"] * P["ear_len"] * hr, P["ear_spread"]
    ue = np.linspace(0, 1, S["ear"])
    wid = ew * (0.55 + 0.9 * ue) * (1 - ue) ** 0.7 + 0.1 * ew
    for side, nm in ((1, "left_ear"), (-1, "right_ear")):
        root = head_c - 0.28 * hl * d + 0.6 * hr * hup + np.array([side * 0.45 * hr, 0, 0])
        e = np.array([side * np.sin(spread), 0, 0]) + np.cos(spread) * hup - 0.3 * d
        e /= np.linalg.norm(e)
        ec = _along(root, root + el * e, S["ear"])
        va, fa = loft(ec, 0.22 * wid + 0.004, wid, ref=d, tip1=ec[-1] + 0.12 * el * e)
        B.add(nm, va, fa, P["c_body"] * 0.85)

    # tail: from the top of the rump, backward and curving down; the end pole is the tail tip
    tail_root = np.array([0.0, yb + 0.5 * bh, -0.47 * bl])
    ut = np.linspace(0, 1, S["tail"])
    tl = P["tail_len"]
    for bend in P["tail_bend"] * np.linspace(1, 0, 6):  # less bend if the tail would reach the ground
        head_ang = P["tail_lift"] - bend * ut
        step = np.stack([np.zeros_like(ut), np.sin(head_ang), -np.cos(head_ang)], 1) * (tl / (S["tail"] - 1))
        tail_c = tail_root + np.concatenate([[[0, 0, 0]], np.cumsum(step[:-1], 0)])
        if tail_c[:, 1].min() > 0.35 * ll:
            break
    trad = P["tail_r"] * (1 - 0.6 * ut) * (1 + P["tail_bush"] * np.sin(np.pi * (0.15 + 0.7 * ut)))
    tdir = tail_c[-1] - tail_c[-2]
    vt, ft = loft(tail_c, trad, trad, ref=X, tip1=tail_c[-1] + tdir / np.linalg.norm(tdir) * 0.6 * trad[-1])
    B.add("tail", vt, ft, P["c_body"] * 0.9, param=ring_values(ut, 0, 1))

    # legs: upper (forearm / gaskin) to the knee / hock, lower (cannon) to the fetlock, then the hoof / paw;
    # rest angles (forward swing of each segment from vertical): front nearly straight, back hock behind the hip
    hh = 1.3 * lr  # hoof height
    rest_ang = {True: (0.05, -0.1), False: (-0.32, 0.44)}
    paw = P["paw"]
    for nm, side, front in LEGS:
        au, al = rest_ang[front]
        seg = (ll - hh) / (np.cos(au) + np.cos(au + al))
        pivot = np.array([side * 0.5 * bw, ll, (0.3 if front else -0.33) * bl])
        knee = pivot + seg * _down(au)
        ankle = knee + seg * _down(au + al)
        # thigh / shoulder bulk from inside the body, slimming to the knee
        w_top = (1 - np.linspace(0, 1, S["upper"] - 2)) ** 1.6
        r_up = 0.85 * lr + ((0.36 if front else 0.44) * bh - 0.85 * lr) * w_top
        vu, fu = _capsule(pivot - 0.3 * bh * _down(au), knee, r_up, 0.9)
        vl, fl = _capsule(knee, ankle, np.linspace(0.8 * lr, 0.66 * lr, S["lower"] - 2), 0.9)
        uo = np.linspace(0, 1, S["hoof"])
        foot_r = 0.75 * lr * (1 + 0.15 * uo)
        hoof_c = np.stack([np.full_like(uo, ankle[0]), ankle[1] + 0.3 * hh - (1.05 * hh) * uo,
                           ankle[2] + paw * 0.6 * foot_r * uo**2], 1)  # fmt: skip
        toe = np.array([ankle[0], 0.0, hoof_c[-1, 2] + 0.3 * paw * foot_r[-1]])
        vo, fo = loft(hoof_c, foot_r, foot_r * (1 + 0.3 * paw), ref=X, tip1=toe)
        w_up = ring_values(np.linspace(0, 1, S["upper"]), 0, 1)[:, None] ** 1.5  # darker down
        B.add(nm + "_upper", vu, fu, (1 - w_up) * P["c_body"] + w_up * (0.5 * P["c_body"] + 0.5 * P["c_leg"]))
        B.add(nm + "_lower", vl, fl, P["c_leg"])
        B.add(nm + "_hoof", vo, fo, P["c_hoof"] if paw < 0.5 else P["c_leg"] * 0.7)
        pivots[nm] = (pivot, knee, front)

    verts, faces, colors, part, param, names = B.build()
    off = B.offset
    pid = {n: i for i, n in enumerate(names)}

    # patches on the coat (rest pose, body / neck / head / upper legs)
    coat = np.isin(part, [pid[n] for n in ("body", "neck", "head")] + [pid[n + "_upper"] for n, _, _ in LEGS])
    for zf, ang, rad in P["patches"]:
        c = np.array([0.8 * bw * np.cos(ang), yb + 0.8 * bh * np.sin(ang), zf * bl])
        w = np.clip((rad * bl - np.linalg.norm(verts - c, axis=1)) / (0.03 * bl), 0, 1)[:, None] * coat[:, None]
        colors = (1 - w) * colors + w * P["c_patch"]

    # keypoints, chosen structurally (indices do not depend on the seed)
    q = RING // 4  # body ring vertex k: 0 up, 2q down; tail (ref x, tangent backward): 3q up
    nb = S["body"]
    kp = {
        "nose": off["snout"] + len(vs) - 1,  # tip pole
        "left_eye": off["left_eye"] + len(ve) - 1,  # outer poles
        "right_eye": off["right_eye"] + len(ve) - 1,
        "left_ear": off["left_ear"] + len(va) - 1,  # tip poles
        "right_ear": off["right_ear"] + len(va) - 1,
        "withers": off["body"] + ring_index(round(0.78 * (nb - 1)), 0),  # top of the back above the shoulders
        "chest": off["body"] + ring_index(nb - 2, 2 * q),  # brisket: low front of the barrel
        "belly": off["body"] + ring_index(nb // 2, 2 * q),
        "tail_base": off["tail"] + ring_index(1, 3 * q),
        "tail_tip": off["tail"] + len(vt) - 1,
        **{f"{nm}_foot": off[nm + "_hoof"] + len(vo) - 1 for nm, _, _ in LEGS},  # toe poles, on the ground
    }

    head_mask = np.isin(part, [pid[n] for n in ("head", "snout", "left_eye", "right_eye", "left_ear", "right_ear")])
    neck_mask, tail_mask = part == pid["neck"], part == pid["tail"]
    leg_masks = [(part == pid[nm + "_upper"], np.isin(part, [pid[nm + "_lower"], pid[nm + "_hoof"]]), *pivots[nm],
                  0.0 if (side > 0) == front else np.pi) for nm, side, front in LEGS]  # fmt: skip
    rest = verts.astype(np.float64)
    stride, flex_amp, nod, sway = P["stride"], P["knee_flex"], P["nod"], P["tail_sway"]
    bob = 0.9 * ll * (1 - np.cos(stride))
    axis = np.array([0.0, yb, 0.0])
    nf = int(num_frames)

    def swing(p, pivot, a):  # rotate so that a segment hanging down swings forward (+z) by a
        return _rotate(p, pivot, "x", -a)

    def pose(t: float) -> np.ndarray:
        ph = 2 * np.pi * (t / nf)
        v = rest.copy()
        for m_up, m_low, pivot, knee, front, offset in leg_masks:
            psi = ph + offset
            flex = flex_amp * max(0.0, np.cos(psi)) ** 2  # the swing phase (leg moving forward) folds the joint
            a_up = stride * np.sin(psi) + (0.35 if front else -0.1) * flex
            a_low = -flex if front else 0.8 * flex  # knee: the hoof trails; hock: the cannon folds forward
            v[m_up] = swing(rest[m_up], pivot, a_up)
            v[m_low] = swing(swing(rest[m_low], knee, a_low), pivot, a_up)
        w = param[neck_mask]
        a_nod = nod * np.sin(2 * ph + 0.6)
        v[neck_mask] = _rotate(rest[neck_mask], neck_base, "x", a_nod * w)
        v[head_mask] = _rotate(rest[head_mask], neck_base, "x", a_nod)
        wt = param[tail_mask]
        v[tail_mask] = _rotate(_rotate(rest[tail_mask], tail_root, "y", sway * np.sin(ph) * wt), tail_root, "x",
                               0.1 * sway * np.sin(2 * ph) * wt)  # fmt: skip
        v = _rotate(v, axis, "z", 0.03 * np.sin(ph))  # roll
        v[:, 1] -= bob * np.sin(ph) ** 2  # lowest with the stance legs at the ends of their swing
        return v.astype(np.float32)

    return _finish("quadruped", seed, P, kp, part, names, rest, faces, colors, nf, pose)


#: Builders of the procedural assets by kind (``registry.PROCEDURAL``).
BUILDERS = {"bird": procedural_bird, "quadruped": procedural_quadruped, "wader": procedural_wader}
