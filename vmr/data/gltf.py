"""glTF 2.0 binary loaders: morph-target animation and skinned (joint) animation.

pygltflib only parses the container; the accessor decoding and all animation maths are here:

- morph targets (``threejs_glb/*.glb``): targets are DELTAS, frame = POSITION + sum_i w_i(t) target_i,
  the weights w(t) keyframed (LINEAR / STEP; one-hot per key in these files);
- skinning (``quaternius_animals/*.glb``): node-local TRS animated per channel (LINEAR lerp for
  translation / scale, slerp for rotation, STEP holds), global transforms through the node
  hierarchy, linear blend skinning v' = sum_j w_j * G_j * IBM_j * v (the skinned mesh node's own
  transform is ignored, as the spec says). CUBICSPLINE samplers use their keyframe values
  (tangents dropped) - none of the shipped files use them.

All primitives of all mesh nodes in the default scene are merged into one triangle list.
Flat-colour PBR materials become per-vertex colours (baseColorFactor, converted from linear to
sRGB display values; COLOR_0 is multiplied in when present).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from vmr.data.assets import finish_mesh
from vmr.data.srgb import linear_from_srgb, srgb_from_linear
from vmr.data.types import AnimatedMesh

_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NORM_DIV = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}

#: Sampling rate for skinned clips (frame units of ``AnimatedMesh.frame``): Quaternius keys
#: are 1/24 s apart, so 24 fps samples every key.
SKIN_FPS = 24.0


def _load(path: str | Path):
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"glTF file not found: {path}")
    st = path.stat()
    return _load_cached(str(path.resolve()), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=16)
def _load_cached(path: str, mtime_ns: int, size: int):
    """Parsed (gltf, buffers); cached because pygltflib's JSON decoding takes ~1 s per Quaternius
    file. Callers must not modify the returned objects."""
    import pygltflib

    g = pygltflib.GLTF2().load(path)
    blob = g.binary_blob()
    buffers = []
    for i, b in enumerate(g.buffers):
        if i == 0 and blob is not None and b.uri is None:
            buffers.append(blob)
        else:
            buffers.append(g.get_data_from_buffer_uri(b.uri))
    return g, buffers


def read_accessor(g, buffers, index: int) -> np.ndarray:
    """Decode accessor ``index`` to a (count, components) array (float32 if normalized).

    Handles byteStride, byteOffset, normalized integers and sparse substitution.
    """
    a = g.accessors[index]
    nc = _COMPONENTS[a.type]
    dt = np.dtype(_DTYPES[a.componentType])
    if a.bufferView is not None:
        bv = g.bufferViews[a.bufferView]
        data = buffers[bv.buffer]
        off = (bv.byteOffset or 0) + (a.byteOffset or 0)
        stride = bv.byteStride or dt.itemsize * nc
        out = np.ndarray(shape=(a.count, nc), dtype=dt, buffer=data, offset=off, strides=(stride, dt.itemsize))
        out = out.copy()
    else:
        out = np.zeros((a.count, nc), dtype=dt)
    if a.sparse is not None:
        sp = a.sparse
        ibv = g.bufferViews[sp.indices.bufferView]
        idt = np.dtype(_DTYPES[sp.indices.componentType])
        idx = np.frombuffer(
            buffers[ibv.buffer], dtype=idt, count=sp.count, offset=(ibv.byteOffset or 0) + (sp.indices.byteOffset or 0)
        )
        vbv = g.bufferViews[sp.values.bufferView]
        vals = np.frombuffer(
            buffers[vbv.buffer],
            dtype=dt,
            count=sp.count * nc,
            offset=(vbv.byteOffset or 0) + (sp.values.byteOffset or 0),
        ).reshape(sp.count, nc)
        out[idx.astype(np.int64)] = vals
    if a.normalized and a.componentType in _NORM_DIV:
        out = np.maximum(out.astype(np.float32) / _NORM_DIV[a.componentType], -1.0)
    return out


def _attr(prim, name: str):
    return getattr(prim.attributes, name, None)


def _triangles(g, buffers, prim, n: int) -> np.ndarray:
    mode = 4 if prim.mode is None else prim.mode
    idx = (
        read_accessor(g, buffers, prim.indices).reshape(-1).astype(np.int64)
        if prim.indices is not None
        else np.arange(n)
    )
    if mode == 4:
        return idx.reshape(-1, 3)
    if mode == 5:  # strip
        t = np.stack([idx[:-2], idx[1:-1], idx[2:]], axis=1)
        t[1::2] = t[1::2][:, [1, 0, 2]]
        return t
    if mode == 6:  # fan
        return np.stack([np.full(len(idx) - 2, idx[0]), idx[1:-1], idx[2:]], axis=1)
    raise ValueError(f"primitive mode {mode} is not triangles (4), strip (5) or fan (6)")


def _base_color(g, prim) -> np.ndarray:
    if prim.material is None:
        return np.ones(4, dtype=np.float32)
    pbr = g.materials[prim.material].pbrMetallicRoughness
    f = pbr.baseColorFactor if pbr is not None and pbr.baseColorFactor is not None else [1, 1, 1, 1]
    return np.asarray(f, dtype=np.float32)


# --------------------------------------------------------------------------------------------
# quaternions and TRS


def quat_slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (x, y, z, w), shortest path."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
    else:
        th = np.arccos(np.clip(d, -1.0, 1.0))
        q = (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the unit quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def trs_matrix(t, r, s) -> np.ndarray:
    """(4, 4) T * R * S."""
    m = np.eye(4)
    m[:3, :3] = quat_matrix(r) * np.asarray(s, dtype=np.float64)[None, :]
    m[:3, 3] = t
    return m


def _node_local(node) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    if node.matrix is not None:
        return None, None, None, np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    t = np.asarray(node.translation if node.translation is not None else [0, 0, 0], dtype=np.float64)
    r = np.asarray(node.rotation if node.rotation is not None else [0, 0, 0, 1], dtype=np.float64)
    s = np.asarray(node.scale if node.scale is not None else [1, 1, 1], dtype=np.float64)
    return t, r, s, None


def sample_sampler(
    times: np.ndarray, values: np.ndarray, interpolation: str, t: float, path: str, period: float | None = None
) -> np.ndarray:
    """Value of a keyframed channel at time t.

    Args:
        times: (K,) key times, increasing.
        values: (K, C) key values (for CUBICSPLINE: (3K, C) in-tangent, value, out-tangent).
        interpolation: "LINEAR", "STEP" or "CUBICSPLINE" (tangents ignored).
        t: time in seconds; clamped to [times[0], times[-1]] unless ``period`` is given.
        path: "rotation" -> slerp of quaternions; anything else -> lerp.
        period: loop length; for times[-1] < t < times[0] + period the value is interpolated
            from the last key back to the first (a clip whose last key is not a copy of the first).
    """
    if interpolation == "CUBICSPLINE":
        values = values.reshape(len(times), 3, -1)[:, 1]
    k = len(times)
    if k == 1 or t <= times[0]:
        return values[0].astype(np.float64)
    if t >= times[-1]:
        end = times[0] + period if period is not None else times[-1]
        if t >= end or end <= times[-1] or interpolation == "STEP":
            return values[-1].astype(np.float64) if t < end or period is None else values[0].astype(np.float64)
        i, j, a = k - 1, 0, float((t - times[-1]) / (end - times[-1]))
        if path == "rotation":
            return quat_slerp(values[i], values[j], a)
        return (1 - a) * values[i].astype(np.float64) + a * values[j].astype(np.float64)
    j = int(np.searchsorted(times, t, side="right"))
    i = j - 1
    if interpolation == "STEP":
        return values[i].astype(np.float64)
    a = float((t - times[i]) / max(times[j] - times[i], 1e-12))
    if path == "rotation":
        return quat_slerp(values[i], values[j], a)
    return (1 - a) * values[i].astype(np.float64) + a * values[j].astype(np.float64)


def _node_parents(g) -> np.ndarray:
    parent = -np.ones(len(g.nodes), dtype=np.int64)
    for i, n in enumerate(g.nodes):
        for c in n.children or []:
            parent[c] = i
    return parent


def _topo_order(g, parent: np.ndarray) -> list[int]:
    order: list[int] = []
    roots = [i for i in range(len(g.nodes)) if parent[i] < 0]
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(g.nodes[i].children or []))
    return order


def _scene_nodes(g) -> list[int]:
    """All nodes reachable from the default scene (or every node when there is no scene)."""
    if not g.scenes:
        return list(range(len(g.nodes)))
    sc = g.scenes[g.scene or 0]
    out, stack = [], list(sc.nodes or [])
    while stack:
        i = stack.pop()
        out.append(i)
        stack.extend(g.nodes[i].children or [])
    return sorted(out)


class _Geometry:
    """Merged primitives of every mesh node: positions, colours, faces, skin data, morph deltas."""

    def __init__(self, g, buffers, node_ids: list[int], color0_space: str = "linear"):
        if color0_space not in ("linear", "srgb"):
            raise ValueError(f"color0_space must be 'linear' or 'srgb'; got {color0_space!r}")
        pos, col, faces, joints, weights, uvs, targets, prim_of = [], [], [], [], [], [], [], []
        self.skin = None
        self.mesh_nodes = []
        self.materials: list[str | None] = []
        base = 0
        for ni in node_ids:
            node = g.nodes[ni]
            if node.mesh is None:
                continue
            self.mesh_nodes.append(ni)
            if node.skin is not None:
                if self.skin is not None and self.skin != node.skin:
                    raise ValueError("several skins in one file are not supported")
                self.skin = node.skin
            for prim in g.meshes[node.mesh].primitives:
                p = read_accessor(g, buffers, _attr(prim, "POSITION")).astype(np.float32)
                n = len(p)
                factor = _base_color(g, prim)[:3]
                c = np.broadcast_to(factor, (n, 3)).astype(np.float32)
                if _attr(prim, "COLOR_0") is not None:
                    vc = read_accessor(g, buffers, _attr(prim, "COLOR_0"))[:, :3].astype(np.float32)
                    # THREE.GLTFExporter wrote a black baseColorFactor next to COLOR_0 for the
                    # horse (three.js multiplied nothing there); an all-zero factor is ignored.
                    if color0_space == "srgb":  # file stores display values (off-spec exporter)
                        vc = linear_from_srgb(vc)
                    c = vc if not factor.any() else c * vc
                c = srgb_from_linear(c)  # linear in glTF; AnimatedMesh colours are display sRGB
                pos.append(p)
                col.append(c)
                faces.append(_triangles(g, buffers, prim, n) + base)
                prim_of.append(np.full(n, len(prim_of), dtype=np.int64))
                self.materials.append(None if prim.material is None else g.materials[prim.material].name)
                if _attr(prim, "TEXCOORD_0") is not None:
                    uv = read_accessor(g, buffers, _attr(prim, "TEXCOORD_0")).astype(np.float32)
                    uvs.append(np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1))  # glTF v-down -> OBJ v-up
                if _attr(prim, "JOINTS_0") is not None:
                    joints.append(read_accessor(g, buffers, _attr(prim, "JOINTS_0")).astype(np.int64))
                    weights.append(read_accessor(g, buffers, _attr(prim, "WEIGHTS_0")).astype(np.float32))
                if prim.targets:
                    targets.append(
                        np.stack(
                            [
                                read_accessor(g, buffers, tg["POSITION"] if isinstance(tg, dict) else tg.POSITION)
                                for tg in prim.targets
                            ]
                        ).astype(np.float32)
                    )
                base += n
        if not pos:
            raise ValueError("no mesh primitives in the default scene")
        self.positions = np.concatenate(pos)
        self.colors = np.clip(np.concatenate(col), 0, 1).astype(np.float32)
        self.faces = np.concatenate(faces).astype(np.int64)
        self.uvs = np.concatenate(uvs) if len(uvs) == len(pos) else None
        self.joints = np.concatenate(joints) if len(joints) == len(pos) else None
        self.weights = np.concatenate(weights) if len(weights) == len(pos) else None
        self.targets = np.concatenate(targets, axis=1) if len(targets) == len(pos) else None  # (T, V, 3)
        self.primitive = np.concatenate(prim_of)


# --------------------------------------------------------------------------------------------
# morph-target animation


def load_gltf_morph(
    path: str | Path,
    name: str | None = None,
    category: str = "",
    topology: str = "",
    animation: int | str = 0,
    color0_space: str = "linear",
) -> AnimatedMesh:
    """Load a glTF binary whose animation keys morph-target weights (DELTA targets).

    Args:
        path: ``.glb`` file.
        animation: index or name of the animation to play.
        color0_space: "linear" (the glTF spec) or "srgb" for files whose exporter stored display
            values in COLOR_0 (threejs_glb/Horse.glb: its COLOR_0 equals the ro.me JSON sRGB
            colours, whereas Flamingo.glb's equals their linearisation).

    Returns:
        AnimatedMesh with ``num_frames`` = number of key intervals of the weight track
        (the last key repeats the first in the shipped files, so frames loop seamlessly),
        ``fps`` = 1 / key spacing; frame(t) evaluates the weights at time t / fps with the
        sampler's interpolation and returns POSITION + sum_i w_i * target_i.
        ``vertex_colors`` from COLOR_0 (times baseColorFactor), ``uvs`` from TEXCOORD_0 converted
        to the OBJ convention the renderers use (v = 0 is the bottom row of the image).
    """
    path = Path(path)
    g, buffers = _load(path)
    geo = _Geometry(g, buffers, _scene_nodes(g), color0_space)
    if geo.targets is None:
        raise ValueError(f"{path}: no morph targets")

    anim = _pick_animation(g, animation, path)
    ch = [c for c in anim.channels if c.target.path == "weights"]
    if not ch:
        raise ValueError(f"{path}: animation {anim.name!r} has no weights channel")
    smp = anim.samplers[ch[0].sampler]
    times = read_accessor(g, buffers, smp.input).reshape(-1).astype(np.float64)
    vals = read_accessor(g, buffers, smp.output).astype(np.float64)
    interp = smp.interpolation or "LINEAR"
    nt = geo.targets.shape[0]
    vals = vals.reshape(-1, nt)
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    num_frames = max(len(times) - 1, 1)
    t0 = float(times[0])
    base = geo.positions.astype(np.float32)
    tg = geo.targets.astype(np.float32)

    def weights_at(t: float) -> np.ndarray:
        return sample_sampler(times, vals, interp, t0 + t * dt, "weights")

    def frame_fn(t: float) -> np.ndarray:
        w = weights_at(float(t) % num_frames).astype(np.float32)
        return base + np.tensordot(w, tg, axes=1)

    # Rest shape = POSITION (zero weights), not mesh.weights: in the shipped files target 0 is
    # all-zero, so POSITION equals frame 0, like the ro.me JSON base shape.
    meta = {"animation": anim.name, "num_targets": nt, "primitive": geo.primitive,
            "primitive_materials": geo.materials}  # fmt: skip
    return finish_mesh(path, "gltf-morph", base.copy(), geo.faces, name=name, category=category, topology=topology,
                       num_frames=num_frames, frame_fn=frame_fn, vertex_colors=geo.colors, uvs=geo.uvs, fps=1.0 / dt,
                       meta=meta)  # fmt: skip


def _pick_animation(g, animation: int | str, path):
    if not g.animations:
        raise ValueError(f"{path}: no animations")
    if isinstance(animation, int):
        return g.animations[animation]
    names = [a.name for a in g.animations]
    low = {n.lower(): i for i, n in enumerate(names) if n}
    if animation.lower() not in low:
        raise ValueError(f"{path}: no animation named {animation!r}; available: {names}")
    return g.animations[low[animation.lower()]]


# --------------------------------------------------------------------------------------------
# skinned animation


class SkinnedAnimator:
    """Evaluates a skinned glTF clip at any time (seconds)."""

    def __init__(self, g, buffers, geo: _Geometry, anim):
        self.g = g
        self.parent = _node_parents(g)
        self.order = _topo_order(g, self.parent)
        self.rest = [_node_local(n) for n in g.nodes]
        skin = g.skins[geo.skin]
        self.joint_nodes = np.asarray(skin.joints, dtype=np.int64)
        if skin.inverseBindMatrices is not None:
            ibm = read_accessor(g, buffers, skin.inverseBindMatrices).astype(np.float64)
            self.ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major -> row-major
        else:
            self.ibm = np.tile(np.eye(4), (len(self.joint_nodes), 1, 1))
        w = geo.weights.astype(np.float64)
        w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
        self.weights = w
        self.joints = geo.joints
        self.positions_h = np.concatenate([geo.positions.astype(np.float64), np.ones((len(geo.positions), 1))], axis=1)
        self.channels = []  # (node, path, times, values, interpolation)
        self.duration = 0.0
        if anim is not None:
            for c in anim.channels:
                if c.target.node is None or c.target.path not in ("translation", "rotation", "scale"):
                    continue
                s = anim.samplers[c.sampler]
                times = read_accessor(g, buffers, s.input).reshape(-1).astype(np.float64)
                vals = read_accessor(g, buffers, s.output).astype(np.float64)
                self.channels.append((c.target.node, c.target.path, times, vals, s.interpolation or "LINEAR"))
                self.duration = max(self.duration, float(times[-1]))
        # Loop period: some clips repeat their first key at the end (Idle), others stop one key
        # short (Walk, Gallop), which then wraps from the last key back to the first.
        self.period = None
        if self.channels and self.duration > 0:
            steps = [np.diff(c[2]).min() for c in self.channels if len(c[2]) > 1]
            key_dt = float(min(steps)) if steps else 0.0
            a, b = self.skin_at(0.0), self.skin_at(self.duration)
            size = float(np.ptp(a, axis=0).max())
            closed = float(np.abs(a - b).max()) <= 1e-3 * size
            self.period = self.duration if closed else self.duration + key_dt

    def globals_at(self, t: float) -> np.ndarray:
        """(N, 4, 4) global node matrices at time t (seconds)."""
        local = {}
        trs = {
            i: (None if r[3] is not None else [r[0].copy(), r[1].copy(), r[2].copy()]) for i, r in enumerate(self.rest)
        }
        for node, path, times, vals, interp in self.channels:
            if trs[node] is None:
                continue
            v = sample_sampler(times, vals, interp, t, path, self.period)
            trs[node][{"translation": 0, "rotation": 1, "scale": 2}[path]] = v
        for i, r in enumerate(self.rest):
            local[i] = r[3] if trs[i] is None else trs_matrix(*trs[i])
        G = np.zeros((len(self.rest), 4, 4))
        for i in self.order:
            p = self.parent[i]
            G[i] = local[i] if p < 0 else G[p] @ local[i]
        return G

    def skin_at(self, t: float) -> np.ndarray:
        """(V, 3) float32 skinned positions at time t (seconds)."""
        G = self.globals_at(t)
        J = G[self.joint_nodes] @ self.ibm  # (J, 4, 4)
        M = np.einsum("vk,vkij->vij", self.weights, J[self.joints])  # (V, 4, 4)
        return np.einsum("vij,vj->vi", M[:, :3, :], self.positions_h).astype(np.float32)


def load_gltf_skinned(
    path: str | Path,
    clip: str | int | None = "Walk",
    name: str | None = None,
    category: str = "",
    topology: str = "",
    fps: float = SKIN_FPS,
) -> AnimatedMesh:
    """Load a skinned glTF binary and play one animation clip.

    Args:
        path: ``.glb`` file with one skin.
        clip: animation name (case-insensitive) or index; None = bind pose only.
        fps: frame units per second for ``frame(t)``.

    Returns:
        AnimatedMesh whose rest ``vertices`` are the skinned pose at clip time 0 (the bind pose
        with clip None), ``num_frames`` = round(period * fps) (>= 1), frame(t) = skinned pose
        at t / fps seconds (looping over the clip). Per-vertex colours from the materials'
        baseColorFactor (sRGB), ``meta["primitive"]`` (V,) primitive index of each vertex,
        ``meta["clips"]`` all clip names, ``meta["period_s"]`` the loop length (the clip's last key
        wraps back to its first when the file does not repeat it), ``meta["bind_vertices"]`` the
        unposed mesh, ``meta["primitive_materials"]`` material name per primitive.
    """
    path = Path(path)
    g, buffers = _load(path)
    geo = _Geometry(g, buffers, _scene_nodes(g))
    if geo.skin is None or geo.joints is None:
        raise ValueError(f"{path}: no skin (JOINTS_0/WEIGHTS_0) on the meshes")
    anim = None if clip is None else _pick_animation(g, clip, path)
    sk = SkinnedAnimator(g, buffers, geo, anim)
    num_frames = max(int(round((sk.period or 0.0) * fps)), 1)
    cache: dict[float, np.ndarray] = {}

    def frame_fn(t: float) -> np.ndarray:
        key = round(float(t) % num_frames, 6)
        if key not in cache:
            if len(cache) > 256:
                cache.clear()
            cache[key] = sk.skin_at(key / fps)
        return cache[key].copy()

    meta = {"clip": None if anim is None else anim.name, "clips": [a.name for a in g.animations],
            "duration_s": sk.duration, "period_s": sk.period, "primitive": geo.primitive,
            "primitive_materials": geo.materials, "bind_vertices": geo.positions.copy(),
            "num_joints": len(sk.joint_nodes)}  # fmt: skip
    return finish_mesh(path, "gltf-skin", frame_fn(0.0), geo.faces, name=name, category=category, topology=topology,
                       num_frames=num_frames, frame_fn=frame_fn, vertex_colors=geo.colors, fps=fps, meta=meta)
