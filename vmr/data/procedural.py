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


BIRD_SEGMENTS = dict(body=14, neck=5, head=10, beak=6, wing=12, tail=7, leg=5, foot=5, eye=5)


def procedural_bird(seed: int = 0, num_frames: int = 48) -> AnimatedMesh:
    """A parametric articulated bird: ellipsoid body, neck, head, beak, eyes, fan tail, two
    wings that flap (bending more toward the tips), a head that turns, legs and feet.

    Args:
        seed: random proportions and colours (the topology is the same for every seed).
        num_frames: frames of one flap / head-turn cycle (loops).

    Returns:
        AnimatedMesh(category="bird", topology="procedural_bird") with per-vertex colours,
        ``meta["keypoints"]`` (name -> vertex index, the bird keypoint list) and
        ``meta["part"]`` (V,) int part label with ``meta["part_names"]``.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1; got {num_frames}")
    rng = np.random.default_rng(seed)
    P = _bird_parts(rng)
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
    head_c = neck_base + np.array([0.0, P["neck_len"] + 0.35 * P["head_r"], 0.06 + 0.5 * P["neck_len"]])
    un = np.linspace(0, 1, S["neck"])
    neck_c = neck_base[None] * (1 - un[:, None]) + head_c[None] * un[:, None]
    rn = (0.55 * bw) * (1 - un) + 0.7 * P["head_r"] * un
    vn, fn = loft(neck_c, rn, rn, ref=(0, 0, 1))
    B.add("neck", vn, fn, P["c_head"] * 0.6 + P["c_body"] * 0.4, param=np.concatenate([[0], un.repeat(RING), [1]]))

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
    er = 0.22 * hr
    for side, nm in ((1, "left_eye"), (-1, "right_eye")):
        ec = head_c + np.array([side * 0.78 * hr, 0.25 * hr, 0.4 * hr])
        ue = np.linspace(0, 1, S["eye"])
        cl = ec[None] + np.outer(ue - 0.5, [side * 1.6 * er, 0, 0])
        pr = er * np.sin(np.pi * (0.08 + 0.84 * ue))
        ve, fe = loft(cl, pr, pr, ref=(0, 1, 0))
        B.add(nm, ve, fe, P["c_eye"])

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
        s_par = np.concatenate([[0.0], uw.repeat(RING), [1.08]])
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
        lc = hip + np.stack([np.zeros_like(ul), -P["leg_len"] * ul, -0.4 * P["leg_len"] * ul], 1)
        vl, fl = loft(lc, 0.018 + 0.012 * (1 - ul), 0.018 + 0.012 * (1 - ul), ref=(0, 0, 1))
        B.add(nm + "_leg", vl, fl, P["c_leg"])
        ankle = lc[-1]
        uf = np.linspace(0, 1, S["foot"])
        fc = ankle + np.stack([np.zeros_like(uf), -0.01 * uf, 0.09 * uf + 0.0 * uf], 1) - np.array([0, 0, 0.02])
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

    meta = {"seed": seed, "keypoints": {k: int(i) for k, i in kp.items()}, "part": part, "part_names": names,
            "params": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in P.items()}}  # fmt: skip
    return finish_mesh("procedural", "procedural", rest, faces, name=f"procedural_bird_{seed}", category="bird",
                       topology="procedural_bird", num_frames=nf, frame_fn=pose,
                       vertex_colors=colors.astype(np.float32), fps=24.0, meta=meta)  # fmt: skip
