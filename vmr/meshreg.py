"""Mesh regularisers: Laplacian (uniform, cotangent) and edge-length terms, and the ARAP energy."""

from __future__ import annotations

from dataclasses import dataclass

import torch


def edges(faces: torch.Tensor) -> torch.Tensor:
    """faces (F, 3) -> unique undirected edges (E, 2) int64."""
    e = torch.cat((faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]), 0).long()
    e = torch.sort(e, dim=1).values
    return torch.unique(e, dim=0)


def uniform_laplacian(verts: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """verts (B, V, 3), edges (E, 2) -> (B, V, 3) vertex minus the mean of its neighbours."""
    b, v, _ = verts.shape
    i, j = edge_index[:, 0], edge_index[:, 1]
    summed = torch.zeros_like(verts).index_add(1, i, verts.index_select(1, j)).index_add(1, j, verts.index_select(1, i))
    deg = torch.zeros(v, dtype=verts.dtype, device=verts.device).index_add(
        0, torch.cat((i, j)), torch.ones(2 * len(i), dtype=verts.dtype, device=verts.device)
    )
    return verts - summed / deg.clamp(min=1).view(1, v, 1)


def laplacian_loss(verts: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """Mean squared norm of the uniform Laplacian."""
    return uniform_laplacian(verts, edge_index).square().sum(-1).mean()


def edge_length_loss(verts: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
    """Variance of edge lengths relative to their mean squared (keeps triangles even)."""
    d = (verts.index_select(1, edge_index[:, 0]) - verts.index_select(1, edge_index[:, 1])).norm(dim=-1)
    return ((d - d.mean(dim=1, keepdim=True)) ** 2).mean() / d.mean().detach().clamp(min=1e-12) ** 2


# ---------------------------------------------------------------------------------------------
# Every gather of vertex rows uses index_select: its backward adds a vertex's edges in index order
# on the CPU, where advanced indexing's backward adds float32 rows with atomics (run-to-run order).
# The reconstruction model's regularisers: Laplacian (uniform or cotangent) and ARAP energies.
# Index tensors of the fixed template topology are built once (MeshTopology.from_faces); every
# energy is a handful of gathers and index_adds over them (no loop over vertices).

LAPLACIAN_MODES = ("uniform", "cotangent")
ARAP_NORMS = ("squared", "l2")
# |a x b| floor of a corner's cotangent (a degenerate corner gets a huge, finite weight) and the
# sqrt(x + eps) of the unsquared ARAP norm (the value; it keeps the gradient finite at 0).
_CROSS_EPS = 1e-12
_L2_EPS = 1e-8
# Jacobi sweeps of the 3x3 symmetric eigen-solver: convergence is quadratic; on 1e5 random
# matrices 3 sweeps leave a relative residual of 1e-5 and 4 reach rounding in float32 and float64
# (one more for float64 as margin).
_JACOBI_SWEEPS = {torch.float32: 4, torch.float64: 5}


@dataclass(frozen=True)
class MeshTopology:
    """Index tensors of a triangle mesh with V vertices, F faces and E undirected edges.

    Fields:
        faces: (F, 3) int64.
        edges: (E, 2) int64, unique undirected edges, i < j, sorted (= :func:`edges` of ``faces``).
        face_edges: (F, 3) int64, ``edges[face_edges[f, k]]`` is the edge opposite corner k of face
            f (corners k + 1, k + 2 mod 3).
        src, dst: (2E,) int64, the directed edges i -> j: both directions of every edge, the first
            E in ``edges`` order, the next E reversed.
        num_vertices: V.
    """

    faces: torch.Tensor
    edges: torch.Tensor
    face_edges: torch.Tensor
    src: torch.Tensor
    dst: torch.Tensor
    num_vertices: int

    @staticmethod
    def from_faces(faces: torch.Tensor, num_vertices: int | None = None) -> MeshTopology:
        """faces (F, 3) int -> the topology; ``num_vertices`` defaults to ``faces.max() + 1``."""
        if not isinstance(faces, torch.Tensor):
            faces = torch.as_tensor(faces)
        if faces.dim() != 2 or faces.shape[1] != 3 or faces.is_floating_point() or len(faces) == 0:
            raise ValueError(f"faces: expected a non-empty integer tensor of shape (F, 3), got {tuple(faces.shape)} "
                             f"{faces.dtype}")  # fmt: skip
        faces = faces.long()
        v = int(faces.max()) + 1 if num_vertices is None else int(num_vertices)
        if int(faces.min()) < 0 or int(faces.max()) >= v:
            raise ValueError(f"faces: indices must lie in [0, {v}), got [{int(faces.min())}, {int(faces.max())}]")
        opposite = torch.stack((faces[:, [1, 2]], faces[:, [2, 0]], faces[:, [0, 1]]), dim=1)  # (F, 3, 2)
        e, inverse = torch.unique(torch.sort(opposite.reshape(-1, 2), dim=1).values, dim=0, return_inverse=True)
        return MeshTopology(
            faces=faces,
            edges=e,
            face_edges=inverse.reshape(-1, 3),
            src=torch.cat((e[:, 0], e[:, 1])),
            dst=torch.cat((e[:, 1], e[:, 0])),
            num_vertices=v,
        )

    def to(self, device) -> MeshTopology:
        return MeshTopology(*(t.to(device) for t in (self.faces, self.edges, self.face_edges, self.src, self.dst)),
                            self.num_vertices)  # fmt: skip


def _check_verts(verts: torch.Tensor, topology: MeshTopology, name: str = "verts") -> None:
    if not isinstance(verts, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(verts).__name__}")
    if not verts.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {verts.dtype}")
    if verts.dim() not in (2, 3) or verts.shape[-2:] != (topology.num_vertices, 3):
        raise ValueError(f"{name}: expected shape (B, {topology.num_vertices}, 3) or ({topology.num_vertices}, 3), "
                         f"got {tuple(verts.shape)}")  # fmt: skip


def cotangent_weights(verts: torch.Tensor, topology: MeshTopology) -> torch.Tensor:
    """Cotangent weights of every undirected edge: verts (..., V, 3) -> (..., E).

    Concretely, ``out[..., e] = (cot alpha + cot beta) / 2`` with alpha, beta the angles opposite
    edge e in its two faces (one on a boundary edge). Not clamped: an obtuse pair gives a
    negative weight. A flat equilateral grid gives 1 / sqrt(3) inside and 1 / (2 sqrt(3)) on the
    boundary.
    """
    _check_verts(verts, topology)
    corners = verts[..., topology.faces, :]  # (..., F, 3, 3)
    a = corners.roll(-1, dims=-2) - corners  # corner k -> k + 1
    b = corners.roll(-2, dims=-2) - corners  # corner k -> k + 2
    cot = (a * b).sum(-1) / torch.linalg.cross(a, b).norm(dim=-1).clamp(min=_CROSS_EPS)  # (..., F, 3)
    out = cot.new_zeros(*cot.shape[:-2], len(topology.edges))
    return out.index_add(-1, topology.face_edges.reshape(-1), 0.5 * cot.flatten(-2))


def weighted_laplacian(verts: torch.Tensor, topology: MeshTopology, weights: torch.Tensor) -> torch.Tensor:
    """Normalised weighted Laplacian: verts (B, V, 3), weights (E,) or (B, E) -> (B, V, 3).

    Concretely, ``out[b, i] = V_i - sum_j w_ij V_j / sum_j w_ij`` over the neighbours j of i
    (0 where the weights of i sum to 0). With cotangent weights it vanishes inside any flat mesh
    (linear precision); with unit weights it is :func:`uniform_laplacian`.
    """
    _check_verts(verts, topology)
    if verts.dim() != 3:
        raise ValueError(f"verts: expected shape (B, V, 3), got {tuple(verts.shape)}")
    b, v, _ = verts.shape
    w = weights.to(verts.dtype).expand(b, len(topology.edges))
    wd = torch.cat((w, w), dim=1)  # (B, 2E) per directed edge
    total = verts.new_zeros(b, v).index_add(1, topology.src, wd)
    mean = verts.new_zeros(b, v, 3).index_add(1, topology.src, wd.unsqueeze(-1) * verts.index_select(1, topology.dst))
    ok = total > 0
    return torch.where(ok.unsqueeze(-1), verts - mean / torch.where(ok, total, 1).unsqueeze(-1), 0)


def laplacian_energy(
    verts: torch.Tensor, topology: MeshTopology, mode: str = "uniform", base: torch.Tensor | None = None
) -> torch.Tensor:
    """Laplacian smoothness: sum over vertices of ||L V||^2, mean over the batch -> scalar.

    Args:
        verts: (B, V, 3) the shapes.
        topology: their :class:`MeshTopology`.
        mode: "uniform" (L = I - A / deg, :func:`uniform_laplacian`) or "cotangent"
            (:func:`weighted_laplacian`, weights of ``base`` clamped at 0, constants).
        base: (V, 3) or (B, V, 3) the shape the cotangent weights come from (no gradient);
            default ``verts`` itself, detached.

    Concretely, ``out = mean_b sum_i |(L V_b)_i|^2``: the sum (not a mean over vertices) keeps a
    weight's meaning fixed whatever V is.
    """
    if mode not in LAPLACIAN_MODES:
        raise ValueError(f"mode: expected one of {LAPLACIAN_MODES}, got {mode!r}")
    _check_verts(verts, topology)
    if verts.dim() != 3:
        raise ValueError(f"verts: expected shape (B, V, 3), got {tuple(verts.shape)}")
    if mode == "uniform":
        lap = uniform_laplacian(verts, topology.edges)
    else:
        ref = verts if base is None else base
        _check_verts(ref, topology, "base")
        lap = weighted_laplacian(verts, topology, cotangent_weights(ref.detach(), topology).clamp(min=0))
    return lap.square().sum(dim=(1, 2)).mean()


def _symmetric_eigen3(a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cyclic Jacobi eigen-decomposition of symmetric (N, 3, 3) -> eigenvalues (N, 3), eigenvectors (N, 3, 3).

    ``a @ vectors[:, :, k] = values[:, k] * vectors[:, :, k]``, unsorted. Each entry is its own
    contiguous (N,) tensor, so a sweep is ~100 elementwise ops on N values: LAPACK's per-matrix
    calls cost ~6 us each on these CPUs (60 ms for 10k matrices), strided (N, 3, 3) updates more.
    """
    m = [[a[:, i, j].contiguous() for j in range(3)] for i in range(3)]
    one, zero = torch.ones_like(m[0][0]), torch.zeros_like(m[0][0])
    tiny = torch.finfo(a.dtype).tiny
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    col = [eye[:, k : k + 1].expand(3, a.shape[0]) for k in range(3)]  # eigenvector columns, (3, N) each
    for _ in range(_JACOBI_SWEEPS.get(a.dtype, 8)):
        for p, q, r in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
            apq, app, aqq = m[p][q], m[p][p], m[q][q]
            # t = tan of the rotation angle (|angle| <= pi / 4) zeroing m[p][q]: Numerical Recipes'
            # sgn(tau) / (|tau| + sqrt(1 + tau^2)), tau = d / (2 apq), times 2|apq| / 2|apq|; 0 when
            # apq = 0 (tiny only keeps 0 / 0 away). sqrt(z) as z rsqrt(z): no branches, no where.
            d = aqq - app
            z = d * d + 4 * apq * apq + tiny
            t = torch.copysign(one, d) * 2 * apq / (d.abs() + z * torch.rsqrt(z))
            c = torch.rsqrt(1 + t * t)
            s = t * c
            arp, arq = m[r][p], m[r][q]
            m[p][p], m[q][q] = app - t * apq, aqq + t * apq
            m[p][q] = m[q][p] = zero
            m[r][p] = m[p][r] = c * arp - s * arq
            m[r][q] = m[q][r] = s * arp + c * arq
            vp, vq = col[p], col[q]
            col[p], col[q] = c * vp - s * vq, s * vp + c * vq
    values = torch.stack((m[0][0], m[1][1], m[2][2]), dim=-1)
    return values, torch.stack(col, dim=-1).permute(1, 0, 2)


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp(min=torch.finfo(x.dtype).tiny ** 0.5)


def best_rotations(s: torch.Tensor) -> torch.Tensor:
    """The rotations maximising tr(R S): (..., 3, 3) -> (..., 3, 3) proper rotations (det +1).

    With S = U diag(sigma) W^T (SVD, sigma descending) this is W diag(1, 1, det(W U^T)) U^T,
    the determinant-fixed SVD solution of the orthogonal Procrustes problem (Sorkine & Alexa's
    ARAP step). Computed without LAPACK: W's first two columns are the top eigenvectors of S^T S
    (Jacobi), u_k = S w_k orthonormalised, and the third columns are w1 x w2 and u1 x u2, which
    carries the determinant fix. Rank-2 S (a flat one-ring) is fine; where S w_2 vanishes (rank
    <= 1) u2 is any unit vector orthogonal to u1, and S = 0 gives the identity.
    """
    shape = s.shape
    m = s.reshape(-1, 3, 3)
    # R is invariant to positive scaling of S: unit Frobenius norm keeps S^T S's squares in range
    m = m / m.flatten(1).abs().amax(1).clamp(min=torch.finfo(m.dtype).tiny)[:, None, None]
    # batched 3x3 products as broadcast sums: bmm's per-matrix calls cost more than the arithmetic
    values, vectors = _symmetric_eigen3((m.unsqueeze(-1) * m.unsqueeze(-2)).sum(1))  # S^T S
    order = values.argsort(dim=1, descending=True)
    vectors = torch.gather(vectors, 2, order.unsqueeze(1).expand(-1, 3, -1))
    w1, w2 = vectors[:, :, 0], vectors[:, :, 1]
    w2 = _unit(w2 - (w2 * w1).sum(-1, keepdim=True) * w1)
    sw1 = (m * w1.unsqueeze(1)).sum(-1)
    sw2 = (m * w2.unsqueeze(1)).sum(-1)
    scale = sw1.norm(dim=-1, keepdim=True)
    u1 = _unit(sw1)
    u2 = sw2 - (sw2 * u1).sum(-1, keepdim=True) * u1
    # fallback for rank <= 1: cross u1 with the axis it is least aligned with
    axis = torch.nn.functional.one_hot(u1.abs().argmin(-1), 3).to(m.dtype)
    degenerate = u2.norm(dim=-1, keepdim=True) <= 1e-7 * scale
    u2 = _unit(torch.where(degenerate, torch.linalg.cross(u1, axis), u2))
    r = (
        w1.unsqueeze(-1) * u1.unsqueeze(-2)
        + w2.unsqueeze(-1) * u2.unsqueeze(-2)
        + torch.linalg.cross(w1, w2).unsqueeze(-1) * torch.linalg.cross(u1, u2).unsqueeze(-2)
    )
    zero = scale.squeeze(-1) <= 0
    r = torch.where(zero[:, None, None], torch.eye(3, dtype=m.dtype, device=m.device), r)
    return r.reshape(shape)


def _arap_terms(verts: torch.Tensor, base: torch.Tensor, topology: MeshTopology):
    """Directed-edge weights (B', 2E), deformed edges (B, 2E, 3) and base edges (B', 2E, 3), B' in {1, B}."""
    _check_verts(verts, topology)
    _check_verts(base, topology, "base")
    if verts.dim() != 3:
        raise ValueError(f"verts: expected shape (B, V, 3), got {tuple(verts.shape)}")
    vb = (base if base.dim() == 3 else base.unsqueeze(0)).detach().to(verts.dtype)
    if vb.shape[0] not in (1, verts.shape[0]):
        raise ValueError(f"base: expected batch 1 or {verts.shape[0]} (as verts), got {vb.shape[0]}")
    w = cotangent_weights(vb, topology).clamp(min=0)
    wd = torch.cat((w, w), dim=1)
    e = verts.index_select(1, topology.src) - verts.index_select(1, topology.dst)
    eb = vb.index_select(1, topology.src) - vb.index_select(1, topology.dst)
    return wd, e, eb


def arap_rotations(verts: torch.Tensor, base: torch.Tensor, topology: MeshTopology) -> torch.Tensor:
    """Best rotation of each one-ring, base -> deformed: verts (B, V, 3), base (V, 3) or (B, V, 3) -> (B, V, 3, 3).

    Concretely, ``out[b, i]`` is the rotation R minimising sum_j w_ij |(V_i - V_j) - R (Vb_i - Vb_j)|^2
    (cotangent weights w of the base, clamped at 0): :func:`best_rotations` of
    S_i = sum_j w_ij (Vb_i - Vb_j)(V_i - V_j)^T. No gradient.
    """
    with torch.no_grad():
        return _rotations(*_arap_terms(verts, base, topology), topology)


def _rotations(wd: torch.Tensor, e: torch.Tensor, eb: torch.Tensor, topology: MeshTopology) -> torch.Tensor:
    """(B, V, 3, 3) best rotations from the terms of :func:`_arap_terms` (no gradient)."""
    with torch.no_grad():
        outer = (wd.unsqueeze(-1) * eb).unsqueeze(-1) * e.detach().unsqueeze(-2)  # (B, 2E, 3, 3)
        s = e.new_zeros(e.shape[0], topology.num_vertices, 3, 3).index_add(1, topology.src, outer)
        return best_rotations(s)


def arap_energy(
    verts: torch.Tensor,
    base: torch.Tensor,
    topology: MeshTopology,
    norm: str = "squared",
    rotations: torch.Tensor | None = None,
) -> torch.Tensor:
    """As-rigid-as-possible energy of deformed shapes against a base shape -> scalar.

    Args:
        verts: (B, V, 3) deformed shapes (differentiable).
        base: (V, 3) or (B, V, 3) the base shape(s) (no gradient): its cotangent weights,
            negatives clamped to 0, weight the edges.
        topology: the shared :class:`MeshTopology`.
        norm: "squared" (default; the energy the SVD rotations minimise, Sorkine & Alexa) or
            "l2" (the paper's Eq. 3 as printed: each edge's norm unsquared, sqrt(x + 1e-8)).
        rotations: (B, V, 3, 3) to use instead of :func:`arap_rotations` (detached either way).

    Concretely, ``out = mean_b sum_i sum_{j in N(i)} w_ij rho(|(V_i - V_j) - R_i (Vb_i - Vb_j)|^2)``
    with rho(x) = x or sqrt(x + 1e-8), the sum over directed edges (each undirected edge twice).
    """
    if norm not in ARAP_NORMS:
        raise ValueError(f"norm: expected one of {ARAP_NORMS}, got {norm!r}")
    wd, e, eb = _arap_terms(verts, base, topology)
    r = _rotations(wd, e, eb, topology) if rotations is None else rotations.detach().to(verts.dtype)
    if r.shape != (verts.shape[0], topology.num_vertices, 3, 3):
        raise ValueError(f"rotations: expected shape ({verts.shape[0]}, {topology.num_vertices}, 3, 3), "
                         f"got {tuple(r.shape)}")  # fmt: skip
    residual = e - (r[:, topology.src] * eb.unsqueeze(-2)).sum(-1)  # e_ij - R_i eb_ij
    sq = residual.square().sum(-1)  # (B, 2E)
    per_edge = sq if norm == "squared" else torch.sqrt(sq + _L2_EPS)
    return (wd * per_edge).sum(1).mean()
