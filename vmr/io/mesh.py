"""Mesh files: read any format trimesh reads, with errors that name the file; write OBJ and GLB.

- :func:`read_mesh` -> :class:`MeshData` (triangles, float32 vertices, optional vertex colours).
  A missing file raises ``FileNotFoundError``; a file that is unreadable, corrupt, of an unknown
  format, without faces or with non-finite vertices raises :class:`vmr.errors.MeshReadError`
  naming the path and the reason.
- :func:`write_obj`: OBJ with per-vertex colours (``v x y z r g b``; trimesh, MeshLab, Blender).
- :func:`write_textured_obj`: OBJ + MTL + PNG with texture coordinates.
- :func:`write_glb`: binary glTF with vertex colours or a texture (through trimesh).

Texture coordinates everywhere here are OBJ's: u to the right, v up, (0, 0) the bottom-left
corner of the texture image (row ``H - 1``); :func:`write_glb` converts them to glTF's v-down.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshReadError

# formats whose parsers read text: bytes that are not UTF-8 mean a corrupt or binary file
_TEXT_FORMATS = {"obj", "off"}


@dataclass(frozen=True)
class MeshData:
    """A triangle mesh as arrays: verts (V, 3) float32, faces (F, 3) int64 in [0, V), colours
    (V, 3) float32 in [0, 1] or None when the file has no colours or texture that trimesh can bake
    into vertex colours; ``path`` the file read."""

    verts: np.ndarray
    faces: np.ndarray
    colours: np.ndarray | None
    path: Path


def _reason(exc: BaseException, path: Path) -> str:
    """Why trimesh failed on ``path``, in the user's terms (its parsers' errors can be indirect)."""
    ext = path.suffix.lower().lstrip(".")
    if ext in _TEXT_FORMATS:
        try:
            path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as bad:
            return f"not a text .{ext} file (byte {bad.start} is not UTF-8): the file is binary or corrupt"
    text = " ".join(str(exc).split())[:300]
    return f"cannot be parsed as .{ext} ({type(exc).__name__}: {text})"


def _load_trimesh(path: Path):
    import trimesh

    ext = path.suffix.lower().lstrip(".")
    formats = set(trimesh.available_formats())
    if ext not in formats:
        shown = ", ".join(sorted(f for f in formats if f in {"obj", "ply", "glb", "gltf", "stl", "off", "dae"}))
        raise MeshReadError(path, f"unknown mesh format {path.suffix or '(no extension)'!r}; readable: {shown}, ...")
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.CRITICAL)  # its parsers log the same failure they raise
    try:
        return trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # any parser failure is "this file cannot be read"; the cause is chained
        raise MeshReadError(path, _reason(exc, path)) from exc
    finally:
        log.setLevel(level)


def _vertex_colours(mesh, path: Path) -> np.ndarray | None:
    """(V, 3) float32 colours of a trimesh mesh (baked from a texture where there is one), or None."""
    kind = getattr(mesh.visual, "kind", None)
    if kind is None:
        return None
    try:  # colours per vertex or face (averaged to the vertices), or a texture sampled at the uvs
        rgba = np.asarray((mesh.visual if kind in ("vertex", "face") else mesh.visual.to_color()).vertex_colors)
    except (ValueError, AttributeError, IndexError, TypeError, KeyError) as exc:  # materials trimesh cannot bake
        warnings.warn(f"{path}: its material cannot be turned into vertex colours ({exc}); the mesh has none",
                      stacklevel=3)  # fmt: skip
        return None
    if rgba.shape != (len(mesh.vertices), 4):
        return None
    return (rgba[:, :3] / 255.0).astype(np.float32)


def read_mesh(path) -> MeshData:
    """Read a triangle mesh from any file trimesh reads (OBJ, PLY, GLB / glTF, STL, OFF, ...).

    Scenes (GLB) are flattened into one mesh; polygons are triangulated; nothing is merged or
    reordered (``process=False``).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        MeshReadError: ``path`` is a folder, an unknown format, unreadable, corrupt, holds no
            faces, has non-finite vertices or face indices outside the vertex list.
    """
    import trimesh

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"mesh {str(p)!r} does not exist")
    if not p.is_file():
        raise MeshReadError(p, "is not a file")
    mesh = _load_trimesh(p)
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshReadError(p, f"holds no triangle mesh (trimesh read a {type(mesh).__name__})")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise MeshReadError(p, "holds no faces: nothing to render or fit")
    if not np.isfinite(verts).all():
        bad = int((~np.isfinite(verts)).any(1).sum())
        raise MeshReadError(p, f"has NaN or Inf coordinates in {bad} of its {len(verts)} vertices")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise MeshReadError(p, f"has face indices in [{faces.min()}, {faces.max()}], outside its {len(verts)} vertices")
    return MeshData(verts.astype(np.float32), faces, _vertex_colours(mesh, p), p)


# ---------------------------------------------------------------------------------------------
# writers


def _check_mesh(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v, f = np.asarray(verts, dtype=np.float64), np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"verts: expected shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces: expected integer shape (F, 3), got {f.shape} {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces: indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    return v, f.astype(np.int64)


def _check_per(x, name: str, n: int, width: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n, width):
        raise ValueError(f"{name}: expected shape ({n}, {width}) ({what}), got {a.shape}")
    return a


def _texture_uint8(texture) -> np.ndarray:
    """(H, W, 3) uint8 or float in [0, 1] -> (H, W, 3) uint8."""
    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] != 3:
        raise ValueError(f"texture: expected an (H, W, 3) image, got shape {t.shape}")
    if t.dtype == np.uint8:
        return t
    return (np.clip(t, 0, 1) * 255 + 0.5).astype(np.uint8)


def write_obj(path, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray | None = None) -> Path:
    """Write an OBJ; with ``colours`` (V, 3) in [0, 1], as ``v x y z r g b`` lines. Returns ``path``.

    verts (V, 3), faces (F, 3) int in [0, V), counter-clockwise seen from outside.
    """
    v, f = _check_mesh(verts, faces)
    lines = ["# written by vmr"]
    if colours is None:
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    else:
        c = _check_per(colours, "colours", len(v), 3, "one RGB per vertex").clip(0, 1)
        lines += [f"v {x:.6f} {y:.6f} {z:.6f} {r:.4f} {g:.4f} {b:.4f}" for (x, y, z), (r, g, b) in zip(v, c)]
    lines += [f"f {a} {b} {c}" for a, b, c in f + 1]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def write_textured_obj(path, verts: np.ndarray, faces: np.ndarray, uvs: np.ndarray, texture: np.ndarray,
                       face_uvs: np.ndarray | None = None) -> tuple[Path, Path, Path]:  # fmt: skip
    """Write ``path`` (OBJ), its MTL and its texture PNG beside it (same stem). Returns the three paths.

    Args:
        verts: (V, 3); faces: (F, 3) int in [0, V).
        uvs: (T, 2) texture coordinates (OBJ convention: v up, see the module docstring).
        texture: (H, W, 3) uint8, or float in [0, 1].
        face_uvs: (F, 3) int in [0, T): the uv of each face corner (seams); None means T == V and
            corner k of face f uses ``uvs[faces[f, k]]``.
    """
    from PIL import Image

    v, f = _check_mesh(verts, faces)
    t = np.asarray(uvs, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 2:
        raise ValueError(f"uvs: expected shape (T, 2), got {t.shape}")
    ft = f if face_uvs is None else np.asarray(face_uvs)
    if face_uvs is None and len(t) != len(v):
        raise ValueError(f"uvs: without face_uvs there must be one per vertex ({len(v)}), got {len(t)}")
    if ft.shape != f.shape or (len(ft) and (ft.min() < 0 or ft.max() >= len(t))):
        raise ValueError(f"face_uvs: expected shape {f.shape} with indices in [0, {len(t)}), got {ft.shape}")
    path = Path(path)
    mtl, png = path.with_suffix(".mtl"), path.with_suffix(".png")
    Image.fromarray(_texture_uint8(texture)).save(png)
    mtl.write_text(f"newmtl material0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {png.name}\n")
    lines = ["# written by vmr", f"mtllib {mtl.name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in t]
    lines.append("usemtl material0")
    lines += [f"f {a}/{ta} {b}/{tb} {c}/{tc}" for (a, b, c), (ta, tb, tc) in zip(f + 1, ft + 1)]
    path.write_text("\n".join(lines) + "\n")
    return path, mtl, png


def _split_seams(v: np.ndarray, f: np.ndarray, t: np.ndarray, ft: np.ndarray):
    """One vertex per distinct (position, uv) corner pair, as glTF needs: -> verts (V', 3), uvs
    (V', 2), faces (F, 3), and (V',) the source vertex of each new one."""
    pairs = np.stack((f.reshape(-1), ft.reshape(-1)), 1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return v[unique[:, 0]], t[unique[:, 1]], inverse.reshape(f.shape), unique[:, 0]


def write_glb(path, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray | None = None,
              uvs: np.ndarray | None = None, texture: np.ndarray | None = None,
              face_uvs: np.ndarray | None = None) -> Path:  # fmt: skip
    """Write a binary glTF (.glb) of one mesh, with vertex ``colours`` (V, 3) in [0, 1] or a
    ``texture`` (H, W, 3) with ``uvs`` (and ``face_uvs``, as for :func:`write_textured_obj`).
    Returns ``path``."""
    import trimesh
    from PIL import Image

    v, f = _check_mesh(verts, faces)
    if (uvs is None) != (texture is None):
        raise ValueError("write_glb: uvs and texture go together (give both or neither)")
    if texture is not None and colours is not None:
        raise ValueError("write_glb: give vertex colours or a texture, not both")
    if texture is not None:
        t = np.asarray(uvs, dtype=np.float64)
        if t.ndim != 2 or t.shape[1] != 2:
            raise ValueError(f"uvs: expected shape (T, 2), got {t.shape}")
        ft = f if face_uvs is None else np.asarray(face_uvs, dtype=np.int64)
        if ft.shape != f.shape or (len(ft) and (ft.min() < 0 or ft.max() >= len(t))):
            raise ValueError(f"face_uvs: expected shape {f.shape} with indices in [0, {len(t)}), got {ft.shape}")
        v2, t2, f2, _ = _split_seams(v, f, t, ft)
        image = Image.fromarray(_texture_uint8(texture))
        visual = trimesh.visual.TextureVisuals(uv=t2, image=image)  # trimesh flips v for glTF on export
        mesh = trimesh.Trimesh(v2, f2, visual=visual, process=False)
    else:
        mesh = trimesh.Trimesh(v, f, process=False)
        if colours is not None:
            c = _check_per(colours, "colours", len(v), 3, "one RGB per vertex").clip(0, 1)
            mesh.visual.vertex_colors = np.concatenate((c * 255 + 0.5, np.full((len(v), 1), 255)), 1).astype(np.uint8)
    path = Path(path)
    path.write_bytes(mesh.export(file_type="glb"))
    return path
