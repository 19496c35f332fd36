"""Static (single-frame) meshes through trimesh: OBJ (+MTL texture), PLY, STL, GLB, ...

The mesh is read with ``process=False`` so vertex order is the file's (OBJ vertices are split
by trimesh only where a position carries several UVs). Texture images become float32 in
[0, 1]; per-vertex colours are kept when the file has them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vmr.data.assets import finish_mesh
from vmr.data.types import AnimatedMesh


def load_static(path: str | Path, name: str | None = None, category: str = "", topology: str = "") -> AnimatedMesh:
    """Load a static mesh file as a one-frame AnimatedMesh.

    Args:
        path: any format trimesh reads; scenes (several geometries) are concatenated.

    Returns:
        AnimatedMesh with ``num_frames`` = 1, ``uvs`` (V, 2; OBJ convention, v = 0 is the bottom
        row of ``texture``, as trimesh returns them for every format) and ``texture`` (Ht, Wt, 3) when
        the file has a UV-textured material, ``vertex_colors`` when it has per-vertex colours.
        Faces are flipped when the signed volume is negative (``meta["winding_flipped"]``).
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    obj = trimesh.load(str(path), process=False)
    if isinstance(obj, trimesh.Scene):
        geoms = list(obj.dump()) if hasattr(obj, "dump") else list(obj.geometry.values())
        if not geoms:
            raise ValueError(f"{path}: scene has no geometry")
        tm = trimesh.util.concatenate(geoms) if len(geoms) > 1 else geoms[0]
    else:
        tm = obj
    verts = np.asarray(tm.vertices, dtype=np.float32)
    faces = np.asarray(tm.faces, dtype=np.int64)

    uvs = texture = vcol = None
    vis = tm.visual
    if getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None and len(vis.uv) == len(verts):
        uvs = np.asarray(vis.uv, dtype=np.float32)
        img = getattr(getattr(vis, "material", None), "image", None)
        if img is None and hasattr(vis.material, "baseColorTexture"):
            img = vis.material.baseColorTexture
        if img is not None:
            texture = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    elif getattr(vis, "kind", None) == "vertex":
        vcol = np.asarray(vis.vertex_colors, dtype=np.float32)[:, :3] / 255.0

    return finish_mesh(path, f"static-{path.suffix.lstrip('.').lower()}", verts, faces, name=name, category=category,
                       topology=topology, vertex_colors=vcol, uvs=uvs, texture=texture)
