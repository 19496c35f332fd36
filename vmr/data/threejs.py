"""Loader for the three.js JSON model format v2 (the ro.me "3 Dreams of Black" animals).

Format (three.js r4x-r6x ``JSONLoader.parseModel``): ``vertices`` is a flat xyz list scaled by
1 / ``scale``; ``faces`` is a flat list of records, each starting with a bit mask:

    bit 0 quad (4 vertex indices, else 3)      bit 4 face normal index
    bit 1 material index                       bit 5 vertex normal indices (one per corner)
    bit 2 face UV index (one per UV layer)     bit 6 face colour index
    bit 3 vertex UV indices (per layer/corner) bit 7 vertex colour indices (one per corner)

followed, in that order, by the announced indices. A quad (a, b, c, d) becomes the triangles
(a, b, d) and (b, c, d), as three.js does. ``morphTargets[k].vertices`` are ABSOLUTE frame
positions; ``morphColors[0].colors`` is per-face RGB in [0, 1] (one per original face record,
so a quad's colour goes to both of its triangles); the face colour index into ``colors``
(0xRRGGBB ints) is the fallback.

Winding: these files are authored counter-clockwise-outward (three.js front faces); the loader
checks with the signed volume and flips all faces if it is negative (recorded in
``meta["winding_flipped"]``). Orientation is left as in the file (+y up already; the registry
applies the family rotation toward +z).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vmr.data.assets import finish_mesh, looping_track
from vmr.data.types import AnimatedMesh

#: Frame rate of the ro.me morph animations. The files carry none; the glTF export of the same
#: artwork (threejs_glb) keys one morph target every 0.1 s, so 10 fps is used for both.
RO_ME_FPS = 10.0


def parse_faces(faces: list[int], num_uv_layers: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode a three.js v2 ``faces`` list.

    Returns:
        tris: (F, 3) int64 triangle vertex indices (quads split into (a, b, d), (b, c, d)).
        record: (F,) int64 index of the face record each triangle came from.
        color_index: (F,) int64 face colour index, -1 when the record has none.
    """
    tris: list[tuple[int, int, int]] = []
    record: list[int] = []
    cidx: list[int] = []
    i, n, r = 0, len(faces), 0
    while i < n:
        mask = int(faces[i])
        i += 1
        quad = mask & 1
        nv = 4 if quad else 3
        idx = faces[i : i + nv]
        i += nv
        if mask & 2:  # material
            i += 1
        if mask & 4:  # face uv
            i += num_uv_layers
        if mask & 8:  # vertex uvs
            i += nv * num_uv_layers
        if mask & 16:  # face normal
            i += 1
        if mask & 32:  # vertex normals
            i += nv
        c = -1
        if mask & 64:  # face colour
            c = int(faces[i])
            i += 1
        if mask & 128:  # vertex colours
            i += nv
        if i > n:
            raise ValueError(f"truncated face record {r} (mask {mask}) at offset {i} > {n}")
        if quad:
            a, b, cc, d = idx
            tris += [(a, b, d), (b, cc, d)]
            record += [r, r]
            cidx += [c, c]
        else:
            tris.append(tuple(idx))
            record.append(r)
            cidx.append(c)
        r += 1
    return (
        np.asarray(tris, dtype=np.int64).reshape(-1, 3),
        np.asarray(record, dtype=np.int64),
        np.asarray(cidx, dtype=np.int64),
    )


def _hex_rgb(values: list[int]) -> np.ndarray:
    v = np.asarray(values, dtype=np.int64).reshape(-1)
    return (np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1) / 255.0).astype(np.float32)


def load_threejs_json(
    path: str | Path, name: str | None = None, category: str = "", topology: str = ""
) -> AnimatedMesh:
    """Load a three.js JSON v2 model with morph-target animation.

    Args:
        path: the ``.json`` file.
        name: asset name (default: file stem).
        category: "bird" / "quadruped" (the registry fills it in).
        topology: shared-topology name (the registry fills it in).

    Returns:
        AnimatedMesh in file units divided by ``scale``; ``num_frames`` = number of morph
        targets (1 when there are none), frames interpolated linearly and looping;
        ``face_colors`` (F, 3) from ``morphColors[0]`` (else ``colors``), ``fps`` = RO_ME_FPS.
    """
    path = Path(path)
    with open(path) as fh:
        d = json.load(fh)
    scale = float(d.get("scale", 1.0) or 1.0)
    verts = (np.asarray(d["vertices"], dtype=np.float64).reshape(-1, 3) / scale).astype(np.float32)
    tris, record, cidx = parse_faces(d["faces"], len(d.get("uvs", [[]])) if d.get("uvs") else 0)

    face_colors = None
    mc = d.get("morphColors") or []
    if mc and mc[0].get("colors"):
        per_record = np.asarray(mc[0]["colors"], dtype=np.float32).reshape(-1, 3)
        if len(per_record) > record.max():
            face_colors = per_record[record]
        elif len(per_record) == len(tris):
            face_colors = per_record
    if face_colors is None and d.get("colors") and (cidx >= 0).all():
        face_colors = _hex_rgb(d["colors"])[cidx]
    if face_colors is not None:
        face_colors = np.clip(face_colors, 0.0, 1.0).astype(np.float32)

    targets = d.get("morphTargets") or []
    if targets:
        frames = np.stack([np.asarray(t["vertices"], dtype=np.float64).reshape(-1, 3) / scale for t in targets]).astype(
            np.float32
        )
        if frames.shape[1] != len(verts):
            raise ValueError(f"{path}: morph targets have {frames.shape[1]} vertices, base has {len(verts)}")
    else:
        frames = verts[None]

    return finish_mesh(path, "threejs-json-v2", verts, tris, name=name, category=category, topology=topology,
                       num_frames=int(frames.shape[0]), frame_fn=looping_track(frames), face_colors=face_colors,
                       fps=RO_ME_FPS, meta={"scale": scale, "morph_names": [t.get("name", "") for t in targets]})
