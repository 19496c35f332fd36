"""The model's mesh template: an icosphere (default) or a star-shaped mesh file, and its mirror symmetry.

The UV map (:mod:`vmr.model.uv`) sends a template vertex to Phi of its direction from the origin,
so it is one-to-one only when every vertex sees the origin along its own ray: a mesh file is
re-centred at its area-weighted surface centroid and rejected if it is not star-shaped about it
(:func:`check_star_shaped`), unless it is replaced by an icosphere fitted to it
(:func:`fit_icosphere_to`).

Symmetry (plane x = 0 of the canonical frame): ``Symmetry.mirror[i]`` is the vertex at
(-x_i, y_i, z_i); centre vertices (x = 0) are their own mirror. The "half" parametrisation keeps
the centre vertices and, of each mirrored pair, the vertex with x > 0: ``Vh = V_centre + V_pairs``
independent vertices, expanded to all V by :func:`expand_symmetric` (mirrored side: x negated;
centre vertices: x = 0 exactly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

# Rays per chunk times faces bounds the (chunk, F, 3) float64 temporaries of the ray test
# (a few such arrays live at once: 2**19 entries keep the peak near 100 MB for any mesh).
_RAY_TEST_ENTRIES = 1 << 19
# Relative distance (of the bounding-box diagonal) within which a vertex counts as the mirror of
# another or as lying on the plane x = 0: above float32 rounding of mesh files, far below any
# edge length of a usable template.
_SYMMETRY_RTOL = 1e-4


@dataclass(frozen=True)
class Symmetry:
    """Mirror symmetry x -> -x of a template with V vertices, Vh of them independent.

    Fields (CPU tensors unless moved with :meth:`to`):
        mirror: (V,) int64, ``mirror[i]`` = index of the vertex at (-x_i, y_i, z_i); an involution.
        centre: (V,) bool, vertices on the plane x = 0 (``mirror[i] == i``).
        half_index: (Vh,) int64 ascending, the independent vertices (centre ones and the x > 0 one
            of each pair).
        expand_index: (V,) int64, ``half_index[expand_index[i]]`` is i or ``mirror[i]``.
        x_sign: (V,) float32, +1 for independent non-centre vertices, -1 for their mirrors, 0 on
            the centre plane.
    """

    mirror: torch.Tensor
    centre: torch.Tensor
    half_index: torch.Tensor
    expand_index: torch.Tensor
    x_sign: torch.Tensor

    @property
    def num_half(self) -> int:
        return int(self.half_index.numel())

    def to(self, device) -> Symmetry:
        return Symmetry(*(t.to(device) for t in (self.mirror, self.centre, self.half_index, self.expand_index,
                                                 self.x_sign)))  # fmt: skip


@dataclass(frozen=True)
class Template:
    """A template mesh in the canonical frame (+y up, head toward +z, symmetry plane x = 0).

    Fields: vertices (V, 3) float32, faces (F, 3) int64 (counter-clockwise seen from outside),
    symmetry (:class:`Symmetry`, or None for a template built with ``symmetric=False``).
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    symmetry: Symmetry | None

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    def to(self, device) -> Template:
        sym = None if self.symmetry is None else self.symmetry.to(device)
        return Template(self.vertices.to(device), self.faces.to(device), sym)


def _as_numpy_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices.detach().cpu() if isinstance(vertices, torch.Tensor) else vertices, dtype=np.float64)
    f = np.asarray(faces.detach().cpu() if isinstance(faces, torch.Tensor) else faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise ValueError(f"vertices: expected shape (V, 3) with V >= 4, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise ValueError(f"faces: expected shape (F, 3) with F >= 4, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise TypeError(f"faces: expected an integer array, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces: indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    if not np.isfinite(v).all():
        raise ValueError("vertices: contains NaN or Inf")
    return v, f.astype(np.int64)


def surface_centroid(vertices, faces) -> np.ndarray:
    """(3,) float64 area-weighted centroid of the surface of a mesh (V, 3), (F, 3)."""
    v, f = _as_numpy_mesh(vertices, faces)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise ValueError("faces: the mesh has zero surface area")
    return (tri.mean(axis=1) * area[:, None]).sum(0) / area.sum()


def ray_hits(origin: np.ndarray, directions: np.ndarray, vertices, faces, tol: float = 1e-9) -> list[np.ndarray]:
    """Every intersection of rays with a mesh (Moller-Trumbore, exact up to float64 rounding).

    Args:
        origin: (3,) common origin of the rays.
        directions: (N, 3) ray directions (any length; distances are in units of that length).
        vertices, faces: the mesh (V, 3), (F, 3).
        tol: slack in barycentric coordinates, so rays through an edge or a vertex hit.

    Returns:
        N arrays: ``out[n]`` holds the parameters t > 0 of the hits o + t d_n, one per face hit
        (unsorted; a ray through a shared edge or vertex lists each face it touches).
    """
    v, f = _as_numpy_mesh(vertices, faces)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    a, e1, e2 = v[f[:, 0]], v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    s = o[None] - a  # (F, 3)
    q = np.cross(s, e1)  # (F, 3), independent of the ray
    scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)  # |det| bound per unit direction
    chunk = max(1, _RAY_TEST_ENTRIES // len(f))
    out: list[np.ndarray] = []
    for start in range(0, len(d), chunk):
        dc = d[start : start + chunk, None, :]  # (n, 1, 3)
        p = np.cross(dc, e2[None])  # (n, F, 3)
        det = (p * e1[None]).sum(-1)
        ok = np.abs(det) > 1e-12 * scale[None] * np.linalg.norm(dc, axis=-1)
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        u = (p * s[None]).sum(-1) * inv
        w = (dc * q[None]).sum(-1) * inv
        t = (q * e2).sum(-1)[None] * inv
        hit = ok & (u >= -tol) & (w >= -tol) & (u + w <= 1 + tol) & (t > 0)
        out.extend(t[n][hit[n]] for n in range(len(dc)))
    return out


def check_star_shaped(vertices, faces, centre=None, rtol: float = 1e-6) -> None:
    """Raise ValueError unless the mesh is star-shaped about ``centre`` (default: its surface centroid).

    Two exact tests: (1) the ray from the centre through each vertex meets the mesh first at that
    vertex (no face hit at a distance below (1 - rtol) of the vertex's); (2) every face, projected
    radially onto the unit sphere about the centre, stays counter-clockwise seen from outside, so
    the radial map (and the UV map through it) does not fold.
    """
    v, f = _as_numpy_mesh(vertices, faces)
    c = surface_centroid(v, f) if centre is None else np.asarray(centre, dtype=np.float64).reshape(3)
    rays = v - c[None]
    length = np.linalg.norm(rays, axis=1)
    if (length <= 1e-12 * max(1.0, length.max())).any():
        raise ValueError(f"template mesh is not star-shaped: vertex {int(np.argmin(length))} lies at the centre")
    hits = ray_hits(c, rays, v, f)  # t = 1 at the vertex itself
    blocked = [i for i, t in enumerate(hits) if (t < 1 - rtol).any()]
    if blocked:
        raise ValueError(
            f"template mesh is not star-shaped about {c.round(4).tolist()}: the rays to {len(blocked)} "
            f"of {len(v)} vertices cross the surface first (e.g. vertices {blocked[:5]}); the UV map needs every "
            "vertex visible from the centre: use fit_icosphere_to(mesh) or another mesh"
        )
    d = rays / length[:, None]
    tri = d[f]
    orient = (np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) * tri.sum(1)).sum(-1)
    folded = np.nonzero(orient <= 0)[0]
    if len(folded):
        raise ValueError(
            f"template mesh is not star-shaped: {len(folded)} of {len(f)} faces turn clockwise (or collapse) when "
            f"projected onto the sphere about {c.round(4).tolist()} (e.g. faces {folded[:5].tolist()}); faces must be "
            "counter-clockwise seen from outside and visible from the centre"
        )


def find_symmetry(vertices) -> Symmetry:
    """Mirror pairs of a mesh symmetric under x -> -x; ValueError naming the vertices without a mirror.

    A vertex within ``_SYMMETRY_RTOL`` (of the bounding-box diagonal) of the plane x = 0 is a centre
    vertex; every other vertex must have a vertex within that distance of its mirror image.
    """
    from scipy.spatial import cKDTree

    v = np.asarray(vertices.detach().cpu() if isinstance(vertices, torch.Tensor) else vertices, dtype=np.float64)
    tol = _SYMMETRY_RTOL * float(np.linalg.norm(v.max(0) - v.min(0)))
    dist, mirror = cKDTree(v).query(v * np.array([-1.0, 1.0, 1.0]))
    centre = np.abs(v[:, 0]) <= tol
    mirror = np.where(centre, np.arange(len(v)), mirror)
    bad = np.nonzero(~centre & ((dist > tol) | (mirror[mirror] != np.arange(len(v))) | (mirror == np.arange(len(v)))))
    if len(bad[0]):
        raise ValueError(
            f"template is not mirror-symmetric under x -> -x: {len(bad[0])} of {len(v)} vertices have no mirror vertex "
            f"within {tol:.3g} (e.g. vertices {bad[0][:5].tolist()}); pass symmetric=False to build it without symmetry"
        )
    independent = centre | (v[:, 0] > 0)
    half_index = np.nonzero(independent)[0]
    position = np.full(len(v), -1, dtype=np.int64)
    position[half_index] = np.arange(len(half_index))
    expand_index = np.where(independent, position, position[mirror])
    x_sign = np.where(centre, 0.0, np.where(independent, 1.0, -1.0))
    return Symmetry(
        mirror=torch.as_tensor(mirror, dtype=torch.int64),
        centre=torch.as_tensor(centre),
        half_index=torch.as_tensor(half_index, dtype=torch.int64),
        expand_index=torch.as_tensor(expand_index, dtype=torch.int64),
        x_sign=torch.as_tensor(x_sign, dtype=torch.float32),
    )


def expand_symmetric(half: torch.Tensor, symmetry: Symmetry) -> torch.Tensor:
    """Independent vertices (B, Vh, 3) -> symmetric vertices (B, V, 3).

    Concretely, ``out[b, i] = (x_sign[i] * half[b, e, 0], half[b, e, 1], half[b, e, 2])`` with
    ``e = expand_index[i]``: mirrored vertices get -x, centre vertices x = 0 exactly (whatever
    ``half`` holds there). Differentiable; also used for symmetric offsets dV.
    """
    if not isinstance(half, torch.Tensor):
        raise TypeError(f"half: expected a torch.Tensor, got {type(half).__name__}")
    if half.dim() != 3 or half.shape[1:] != (symmetry.num_half, 3):
        raise ValueError(f"half: expected shape (B, {symmetry.num_half}, 3), got {tuple(half.shape)}")
    index = symmetry.expand_index.to(half.device)
    sign = torch.ones(index.numel(), 3, dtype=half.dtype, device=half.device)
    sign[:, 0] = symmetry.x_sign.to(half)
    return half.index_select(1, index) * sign


def half_of(vertices: torch.Tensor, symmetry: Symmetry) -> torch.Tensor:
    """Full vertices (B, V, 3) -> their independent vertices (B, Vh, 3) (``vertices[:, half_index]``)."""
    if vertices.dim() != 3 or vertices.shape[1] != symmetry.mirror.numel() or vertices.shape[2] != 3:
        raise ValueError(f"vertices: expected shape (B, {symmetry.mirror.numel()}, 3), got {tuple(vertices.shape)}")
    return vertices[:, symmetry.half_index.to(vertices.device)]


def mirror_vertices(vertices: torch.Tensor, symmetry: Symmetry) -> torch.Tensor:
    """(B, V, 3) -> (B, V, 3) the mirrored shape: ``out[b, i] = (-x, y, z)`` of ``vertices[b, mirror[i]]``."""
    if vertices.dim() != 3 or vertices.shape[1] != symmetry.mirror.numel() or vertices.shape[2] != 3:
        raise ValueError(f"vertices: expected shape (B, {symmetry.mirror.numel()}, 3), got {tuple(vertices.shape)}")
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=vertices.dtype, device=vertices.device)
    return vertices[:, symmetry.mirror.to(vertices.device)] * flip


def _symmetrised(v: np.ndarray, sym: Symmetry) -> np.ndarray:
    """Vertices snapped to exact symmetry: centre x = 0, mirrors exactly (-x, y, z) of the independent ones."""
    half = torch.as_tensor(v[sym.half_index.numpy()], dtype=torch.float64)[None]
    return expand_symmetric(half, sym)[0].numpy()


def template_from_mesh(vertices, faces, symmetric: bool = True) -> Template:
    """A template from a mesh (V, 3), (F, 3): re-centred at its surface centroid, checked star-shaped.

    With ``symmetric`` (default) the mesh must be mirror-symmetric under x -> -x (see
    :func:`find_symmetry`); its vertices are snapped to exact symmetry (centre x = 0).
    """
    v, f = _as_numpy_mesh(vertices, faces)
    v = v - surface_centroid(v, f)[None]
    sym = None
    if symmetric:
        sym = find_symmetry(v)
        v = _symmetrised(v, sym)
    check_star_shaped(v, f, centre=np.zeros(3))
    return Template(torch.as_tensor(v, dtype=torch.float32), torch.as_tensor(f, dtype=torch.int64), sym)


def _icosphere_mesh(subdivisions: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if not isinstance(subdivisions, int) or isinstance(subdivisions, bool) or not 0 <= subdivisions <= 7:
        raise ValueError(f"subdivisions: expected an int in [0, 7], got {subdivisions!r}")
    if not radius > 0:
        raise ValueError(f"radius: expected > 0, got {radius!r}")
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def icosphere_template(subdivisions: int = 3, radius: float = 1.0) -> Template:
    """trimesh's icosphere as a template; level 3 has 642 vertices and 1,280 faces (poles on +-y)."""
    v, f = _icosphere_mesh(subdivisions, radius)
    sym = find_symmetry(v)
    return Template(torch.as_tensor(_symmetrised(v, sym), dtype=torch.float32), torch.as_tensor(f), sym)


def fit_icosphere_to(mesh, faces=None, subdivisions: int = 3, symmetric: bool = True) -> Template:
    """An icosphere whose vertices are moved along their rays from the mesh's surface centroid onto
    the mesh, at the farthest hit (so the result wraps the outside of a non-star-shaped mesh).

    Args:
        mesh: anything with ``vertices`` and ``faces`` (a trimesh.Trimesh, a :class:`Template`), or
            vertices (V, 3) with ``faces`` (F, 3) given.
        subdivisions: the icosphere's level (3: 642 vertices).
        symmetric: centroid x set to 0, result mirror-symmetric (rays of mirrored vertices are mirrored).

    ValueError if some ray misses the mesh (the centroid outside it, or holes).
    """
    if faces is None:
        if not (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):
            raise TypeError(f"mesh: expected an object with vertices and faces, or vertices with faces=, got "
                            f"{type(mesh).__name__}")  # fmt: skip
        mesh, faces = mesh.vertices, mesh.faces
    v, f = _as_numpy_mesh(mesh, faces)
    centre = surface_centroid(v, f)
    if symmetric:
        centre[0] = 0.0
    dirs, sphere_faces = _icosphere_mesh(subdivisions, 1.0)
    hits = ray_hits(centre, dirs, v, f)
    missed = [i for i, t in enumerate(hits) if len(t) == 0]
    if missed:
        raise ValueError(
            f"fit_icosphere_to: {len(missed)} of {len(dirs)} rays from the centroid {centre.round(4).tolist()} "
            "miss the mesh (is it closed, and the centroid inside it?)"
        )
    radius = np.array([t.max() for t in hits])
    return template_from_mesh(centre[None] + dirs * radius[:, None], sphere_faces, symmetric=symmetric)


def load_template(path, fit: str = "reject", subdivisions: int = 3, symmetric: bool = True) -> Template:
    """A template from a mesh file trimesh reads.

    Args:
        path: the mesh file (OBJ, PLY, GLB, ...), in the canonical frame.
        fit: "reject" (default): use the mesh itself, ValueError if it is not star-shaped;
            "icosphere": :func:`fit_icosphere_to` it (level ``subdivisions``).
        symmetric: require (and snap to) mirror symmetry under x -> -x.
    """
    import trimesh

    if fit not in ("reject", "icosphere"):
        raise ValueError(f"fit: expected one of ('reject', 'icosphere'), got {fit!r}")
    mesh = trimesh.load(str(path), force="mesh", process=True)
    if fit == "icosphere":
        return fit_icosphere_to(mesh.vertices, mesh.faces, subdivisions, symmetric)
    return template_from_mesh(mesh.vertices, mesh.faces, symmetric)
