"""Chamfer distance between a predicted and a ground-truth mesh, after normalisation and ICP.

Protocol (:class:`ChamferProtocol`; every number below is one of its fields):

1. Normalise each mesh on its own: centre it at its surface centroid (the area-weighted mean of
   the surface, exact) and scale it so that the RMS distance of its surface to that centroid is
   ``extent / 2`` (exact: the second moment of each triangle). A sphere of any size becomes one of
   diameter ``extent``. Both quantities are invariant under rotation, so a rotated and scaled copy
   of a mesh normalises to a rotated copy of the normalised mesh.
2. Sample ``num_points`` points uniformly on each normalised surface
   (``trimesh.sample.sample_surface``; seed ``seed`` for the prediction, ``seed + 1`` for the ground
   truth, so that two copies of one mesh are two independent samplings and the result shows the
   sampling floor, about 0.01 extent at 10k points, instead of an exact 0).
3. Align the predicted points to the ground-truth points by rigid ICP (``trimesh.registration.icp``:
   rotation and translation, no scale, no reflection), from each of ``yaw_starts`` rotations about
   +y (k * 360 / yaw_starts degrees, the canonical up axis of both meshes) for
   ``start_iterations`` iterations, then the start of lowest ICP cost (mean squared residual)
   continued for at most ``icp_iterations`` iterations, until the cost changes by less than
   ``icp_tolerance``. ``icp=False``
   skips this step (the meshes are compared as normalised).
4. Distances: ``pred_to_gt`` = mean over predicted points of the Euclidean distance to the nearest
   ground-truth point; ``gt_to_pred`` the reverse; ``symmetric`` = (pred_to_gt + gt_to_pred) / 2.
   All in units of the normalised meshes (fractions of ``extent`` when ``extent`` = 1); unsquared.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class ChamferProtocol:
    """Settings of :func:`chamfer_distance` (the module docstring states the protocol).

    num_points: points sampled on each surface. extent: the normalised meshes' size (twice their
    RMS surface radius). seed: sampling seed of the prediction (the ground truth uses seed + 1).
    icp: align by rigid ICP. yaw_starts: ICP starts, rotations about +y spread evenly (1 = identity
    only), each run ``start_iterations``; icp_iterations / icp_tolerance: the best start's
    iteration cap and ICP's stop on the change of cost.
    """

    num_points: int = 10_000
    extent: float = 1.0
    seed: int = 0
    icp: bool = True
    icp_iterations: int = 50
    start_iterations: int = 8
    icp_tolerance: float = 1e-7
    yaw_starts: int = 4

    def __post_init__(self):
        for name in ("num_points", "icp_iterations", "start_iterations", "yaw_starts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ChamferProtocol.{name}={v!r}: expected a positive integer")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"ChamferProtocol.seed={self.seed!r}: expected an integer >= 0")
        for name in ("extent", "icp_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ChamferProtocol.{name}={v!r}: expected a finite number > 0")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ChamferResult:
    """pred_to_gt, gt_to_pred, symmetric: the distances of the protocol (step 4); icp_cost: ICP's
    final mean squared residual (0 without ICP); transform: (4, 4) float64 rigid map applied to the
    normalised prediction's points (identity without ICP)."""

    pred_to_gt: float
    gt_to_pred: float
    symmetric: float
    icp_cost: float
    transform: np.ndarray

    def to_dict(self) -> dict:
        return {"pred_to_gt": self.pred_to_gt, "gt_to_pred": self.gt_to_pred, "symmetric": self.symmetric,
                "icp_cost": self.icp_cost}  # fmt: skip


def _as_mesh_arrays(vertices, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 and (F, 3) int64 numpy copies of a mesh given as arrays or tensors; checked."""
    v = np.asarray(vertices.detach().cpu() if hasattr(vertices, "detach") else vertices, dtype=np.float64)
    f = np.asarray(faces.detach().cpu() if hasattr(faces, "detach") else faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise ValueError(f"{name} vertices: expected shape (V, 3) with V >= 3, got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError(f"{name} vertices: contain NaN or Inf")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{name} faces: expected an integer array of shape (F, 3), F >= 1, got {f.shape} {f.dtype}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"{name} faces: indices must lie in [0, {v.shape[0]}), got [{f.min()}, {f.max()}]")
    return v, f.astype(np.int64)


def surface_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float]:
    """Surface centroid (3,) and RMS distance of the surface to it, both exact (area-weighted).

    Concretely, with corners a, b, c and area A_f of face f: centroid = sum_f A_f (a + b + c) / 3
    / sum_f A_f, and the mean of |x|^2 over a triangle (x relative to the centroid) is
    (|a|^2 + |b|^2 + |c|^2 + a.b + b.c + c.a) / 6. Raises ValueError on a surface of zero area.
    """
    corners = vertices[faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    total = area.sum()
    if not total > 0:
        raise ValueError("mesh has zero surface area; a Chamfer distance needs a surface")
    centre = (area[:, None] * corners.mean(1)).sum(0) / total
    a, b, c = (corners - centre).transpose(1, 0, 2)
    second = ((a * a).sum(1) + (b * b).sum(1) + (c * c).sum(1) + (a * b).sum(1) + (b * c).sum(1)
              + (c * a).sum(1)) / 6.0  # fmt: skip
    return centre, float(math.sqrt((area * second).sum() / total))


def normalize_mesh(vertices, faces, extent: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices -> (V, 3) float64 normalised vertices (step 1 of the protocol), and faces (F, 3).

    Concretely, ``out = (vertices - centroid) * extent / (2 rms)`` (:func:`surface_moments`).
    """
    v, f = _as_mesh_arrays(vertices, faces, "mesh")
    centre, rms = surface_moments(v, f)
    return (v - centre) * (extent / (2.0 * rms)), f


def sample_points(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, 3) float64 points uniform on the surface (``trimesh.sample.sample_surface``, seeded)."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, int(count), seed=int(seed))
    return np.asarray(points, dtype=np.float64)


def _yaw(angle: float) -> np.ndarray:
    """(4, 4) rotation by ``angle`` radians about +y."""
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = c, s, -s, c
    return m


def _icp(source: np.ndarray, target: np.ndarray, initial: np.ndarray, iterations: int, tolerance: float):
    matrix, moved, cost = trimesh.registration.icp(source, target, initial=initial, threshold=tolerance,
                                                   max_iterations=iterations, reflection=False, translation=True,
                                                   scale=False)  # fmt: skip
    return np.asarray(matrix), np.asarray(moved), float(cost)


def align_icp(source: np.ndarray, target: np.ndarray,
              protocol: ChamferProtocol) -> tuple[np.ndarray, np.ndarray, float]:  # fmt: skip
    """Rigid ICP of source (N, 3) onto target (M, 3) -> (transform (4, 4), transformed source (N, 3),
    cost) (step 3 of the protocol): ``start_iterations`` from each yaw start, then the start of
    lowest cost continued to convergence (at most ``icp_iterations`` more)."""
    starts = [_icp(source, target, _yaw(2 * math.pi * k / protocol.yaw_starts),
                   min(protocol.start_iterations, protocol.icp_iterations), protocol.icp_tolerance)
              for k in range(protocol.yaw_starts)]  # fmt: skip
    best = min(starts, key=lambda r: r[2])
    return _icp(source, target, best[0], protocol.icp_iterations, protocol.icp_tolerance)


def nearest_distances(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N,) Euclidean distance from each of points (N, 3) to its nearest point of reference (M, 3)."""
    d, _ = cKDTree(reference).query(points, k=1)
    return np.asarray(d, dtype=np.float64)


def chamfer_distance(pred_vertices, pred_faces, gt_vertices, gt_faces,
                     protocol: ChamferProtocol | None = None) -> ChamferResult:  # fmt: skip
    """Chamfer distance of a predicted mesh to a ground-truth mesh by :class:`ChamferProtocol`.

    Args:
        pred_vertices (V, 3), pred_faces (F, 3): the prediction (numpy arrays or torch tensors).
        gt_vertices (V', 3), gt_faces (F', 3): the ground truth, in any frame, position and scale.
        protocol: the settings (default :class:`ChamferProtocol`()).

    Returns:
        :class:`ChamferResult`. Concretely, with P the normalised predicted samples after ICP and
        G the normalised ground-truth samples, ``pred_to_gt = mean_p min_g |p - g|``,
        ``gt_to_pred = mean_g min_p |g - p|``, ``symmetric`` their mean.
    """
    protocol = ChamferProtocol() if protocol is None else protocol
    if not isinstance(protocol, ChamferProtocol):
        raise TypeError(f"protocol: expected a ChamferProtocol, got {type(protocol).__name__}")
    pv, pf = _as_mesh_arrays(pred_vertices, pred_faces, "predicted")
    gv, gf = _as_mesh_arrays(gt_vertices, gt_faces, "ground-truth")
    pv, _ = normalize_mesh(pv, pf, protocol.extent)
    gv, _ = normalize_mesh(gv, gf, protocol.extent)
    p = sample_points(pv, pf, protocol.num_points, protocol.seed)
    g = sample_points(gv, gf, protocol.num_points, protocol.seed + 1)
    transform, cost = np.eye(4), 0.0
    if protocol.icp:
        transform, p, cost = align_icp(p, g, protocol)
    p2g = float(nearest_distances(p, g).mean())
    g2p = float(nearest_distances(g, p).mean())
    return ChamferResult(p2g, g2p, 0.5 * (p2g + g2p), cost, transform)
