"""Mesh regularisers of the model: topology, cotangent weights, Laplacian energies, ARAP."""

import math

import numpy as np
import pytest
import torch
import trimesh

from vmr import meshreg as M


def _ico(level, dtype=torch.float64):
    m = trimesh.creation.icosphere(level)
    return torch.tensor(m.vertices, dtype=dtype), torch.tensor(m.faces, dtype=torch.int64)


def _tri_grid(n):
    """Flat equilateral triangle lattice, n x n points."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack((i + j / 2, j * math.sqrt(3) / 2, 0 * i), -1).reshape(-1, 3)
    idx = (i * n + j)[:-1, :-1].reshape(-1)
    f = np.concatenate((np.stack((idx, idx + n, idx + 1), 1), np.stack((idx + n, idx + n + 1, idx + 1), 1)))
    return torch.tensor(v, dtype=torch.float64), torch.tensor(f)


def _square_grid(n):
    """n x n points of the unit-spaced square grid, each cell split along its (i, j)-(i+1, j+1) diagonal."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack((i, j, 0 * i), -1).reshape(-1, 3).astype(np.float64)
    idx = (i * n + j)[:-1, :-1].reshape(-1)
    f = np.concatenate((np.stack((idx, idx + n, idx + n + 1), 1), np.stack((idx, idx + n + 1, idx + 1), 1)))
    interior = ((i > 0) & (i < n - 1) & (j > 0) & (j < n - 1)).reshape(-1)
    return torch.tensor(v), torch.tensor(f), torch.tensor(interior)


def _random_rigid(dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64, generator=g))
    q = q * torch.sign(torch.linalg.det(q))  # a rotation
    return q.to(dtype), torch.randn(3, dtype=torch.float64, generator=g).to(dtype)


def _boundary_edges(topo):
    count = torch.bincount(topo.face_edges.reshape(-1), minlength=len(topo.edges))
    return count == 1


def test_topology_indices():
    v, f = _ico(2)
    topo = M.MeshTopology.from_faces(f)
    assert torch.equal(topo.edges, M.edges(f))
    assert topo.num_vertices == len(v) and len(topo.src) == 2 * len(topo.edges)
    for k in range(3):
        opposite = torch.sort(f[:, [(k + 1) % 3, (k + 2) % 3]], dim=1).values
        assert torch.equal(topo.edges[topo.face_edges[:, k]], opposite)
    assert torch.equal(torch.sort(torch.stack((topo.src, topo.dst), 1), 1).values, topo.edges.repeat(2, 1))
    with pytest.raises(ValueError, match="faces"):
        M.MeshTopology.from_faces(torch.zeros(4, 2, dtype=torch.int64))
    with pytest.raises(ValueError, match="faces"):
        M.MeshTopology.from_faces(f, num_vertices=10)


def test_cotangent_weights_of_a_regular_tetrahedron():
    v = torch.tensor([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=torch.float64)
    f = torch.tensor([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    w = M.cotangent_weights(v, M.MeshTopology.from_faces(f))
    # every angle is 60 degrees, every edge in two faces: (cot 60 + cot 60) / 2 = 1 / sqrt(3)
    torch.testing.assert_close(w, torch.full((6,), 1 / math.sqrt(3), dtype=torch.float64))


def test_cotangent_weights_of_a_flat_equilateral_grid():
    v, f = _tri_grid(5)
    topo = M.MeshTopology.from_faces(f)
    w = M.cotangent_weights(v, topo)
    boundary = _boundary_edges(topo)
    assert 0 < int(boundary.sum()) < len(w)
    torch.testing.assert_close(w[~boundary], torch.full_like(w[~boundary], 1 / math.sqrt(3)))
    torch.testing.assert_close(w[boundary], torch.full_like(w[boundary], 1 / (2 * math.sqrt(3))))
    # batched input gives per-item weights; a rigid motion leaves them unchanged
    rot, t = _random_rigid(torch.float64)
    wb = M.cotangent_weights(torch.stack((v, v @ rot.T + t, 2 * v)), topo)
    torch.testing.assert_close(wb, w.expand(3, -1))


def test_cotangent_weights_right_and_obtuse_triangles():
    # unit square split along a diagonal: the right angles face the diagonal (cot 90 = 0), the
    # 45-degree angles face the sides (cot 45 = 1, one face each: 1/2)
    sq = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=torch.float64)
    topo = M.MeshTopology.from_faces(torch.tensor([[0, 1, 2], [0, 2, 3]]))
    w = dict(zip(map(tuple, topo.edges.tolist()), M.cotangent_weights(sq, topo).tolist()))
    assert abs(w[(0, 2)]) < 1e-12
    for e in ((0, 1), (1, 2), (2, 3), (0, 3)):
        assert abs(w[e] - 0.5) < 1e-12
    # an obtuse apex gives the opposite edge a negative weight (not clamped here)
    tri = torch.tensor([[0, 0, 0], [2, 0, 0], [1, 0.3, 0]], dtype=torch.float64)
    topo = M.MeshTopology.from_faces(torch.tensor([[0, 1, 2]]))
    w = dict(zip(map(tuple, topo.edges.tolist()), M.cotangent_weights(tri, topo).tolist()))
    apex = 2 * math.atan(1 / 0.3)
    assert w[(0, 1)] < 0 and abs(w[(0, 1)] - 0.5 / math.tan(apex)) < 1e-12
    assert abs(w[(1, 2)] - 0.5 / math.tan(math.atan(0.3))) < 1e-12


def _to_plane(v, seed=0):
    rot, t = _random_rigid(torch.float64, seed)
    return v @ rot.T + t


def test_laplacians_vanish_inside_a_plane_grid():
    v, f, interior = _square_grid(6)
    topo = M.MeshTopology.from_faces(f)
    p = _to_plane(v)[None]
    uniform = M.uniform_laplacian(p, topo.edges)[0]
    assert float(uniform[interior].abs().max()) < 1e-12
    assert float(uniform[~interior].norm(dim=1).min()) > 0.1  # on the boundary it is not 0
    # cotangent weights have linear precision: 0 inside any flat mesh, also an irregular one
    g = torch.Generator().manual_seed(2)
    jittered = v + torch.cat((torch.rand(len(v), 2, dtype=torch.float64, generator=g) * 0.3 - 0.15,
                              torch.zeros(len(v), 1, dtype=torch.float64)), 1)  # fmt: skip
    q = _to_plane(jittered, 1)[None]
    cot = M.weighted_laplacian(q, topo, M.cotangent_weights(q[0], topo))[0]
    assert float(cot[interior].abs().max()) < 1e-12
    assert float(M.uniform_laplacian(q, topo.edges)[0][interior].norm(dim=1).max()) > 1e-2  # the uniform one is not


def _dense_uniform(v, f):
    n = len(v)
    a = torch.zeros(n, n, dtype=torch.float64)
    for tri in f.tolist():
        for k in range(3):
            a[tri[k], tri[(k + 1) % 3]] = a[tri[(k + 1) % 3], tri[k]] = 1
    return torch.eye(n, dtype=torch.float64) - a / a.sum(1, keepdim=True)


def _dense_cotangent(v, f):
    n = len(v)
    w = torch.zeros(n, n, dtype=torch.float64)
    for tri in f.tolist():
        for k in range(3):
            i, j, o = tri[(k + 1) % 3], tri[(k + 2) % 3], tri[k]
            a, b = (v[i] - v[o]).tolist(), (v[j] - v[o]).tolist()
            cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
            half_cot = 0.5 / math.tan(math.acos(cos))
            w[i, j] += half_cot
            w[j, i] += half_cot
    return w


def test_laplacian_energy_against_dense_references():
    v, f = _ico(1)
    topo = M.MeshTopology.from_faces(f)
    g = torch.Generator().manual_seed(3)
    verts = v + 0.1 * torch.randn(3, *v.shape, dtype=torch.float64, generator=g)
    lu = _dense_uniform(v, f)
    want = torch.stack([(lu @ x).square().sum() for x in verts]).mean()
    torch.testing.assert_close(M.laplacian_energy(verts, topo), want)
    # a sum over vertices: the existing per-vertex mean laplacian_loss times V (one shape)
    torch.testing.assert_close(M.laplacian_energy(verts[:1], topo), M.laplacian_loss(verts[:1], topo.edges) * len(v))
    base = v * torch.tensor([1.3, 1.0, 0.8], dtype=torch.float64)  # weights of an ellipsoid, some obtuse
    w = _dense_cotangent(base, f).clamp(min=0)
    lc = torch.eye(len(v), dtype=torch.float64) - w / w.sum(1, keepdim=True)
    want = torch.stack([(lc @ x).square().sum() for x in verts]).mean()
    torch.testing.assert_close(M.laplacian_energy(verts, topo, "cotangent", base=base), want)
    # without a base the weights come from the shapes themselves
    own = torch.stack([((torch.eye(len(v), dtype=torch.float64) - (wx := _dense_cotangent(x, f).clamp(min=0))
                         / wx.sum(1, keepdim=True)) @ x).square().sum() for x in verts]).mean()  # fmt: skip
    torch.testing.assert_close(M.laplacian_energy(verts, topo, "cotangent"), own)


def _svd_rotations(s):
    """Reference: W diag(1, 1, det(W U^T)) U^T from torch.linalg.svd."""
    u, _, vh = torch.linalg.svd(s)
    w = vh.mT
    d = torch.linalg.det(w @ u.mT)
    fix = torch.diag_embed(torch.stack((torch.ones_like(d), torch.ones_like(d), d), -1))
    return w @ fix @ u.mT


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 3e-6)])
def test_best_rotations_against_svd(dtype, tol):
    g = torch.Generator().manual_seed(4)
    s = torch.randn(3000, 3, 3, dtype=torch.float64, generator=g)
    s[:500] = s[:500] @ torch.diag(torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))  # rank 2: flat one-rings
    s[500:1000] *= torch.sign(torch.linalg.det(s[500:1000]))[:, None, None] * -1  # det < 0: reflections
    s[1000:1010] *= 1e6
    s = s.to(dtype)
    r = M.best_rotations(s)
    close = 1e-10 if dtype == torch.float64 else 5e-4  # float32: S^T S squares the conditioning
    torch.testing.assert_close(r, _svd_rotations(s.double()).to(dtype), atol=close, rtol=0)
    eye = torch.eye(3, dtype=dtype)
    assert float((r @ r.mT - eye).abs().max()) < tol and float((torch.linalg.det(r) - 1).abs().max()) < tol
    # rank 1 (all edges parallel): any rotation mapping the one direction is optimal; check the trace
    a = torch.randn(200, 3, 1, dtype=torch.float64, generator=g) * torch.randn(
        200, 1, 3, dtype=torch.float64, generator=g
    )
    r1 = M.best_rotations(a.to(dtype)).double()
    best = torch.linalg.svdvals(a)[:, 0]
    torch.testing.assert_close(torch.einsum("nij,nji->n", r1, a), best, atol=tol * 10, rtol=tol * 10)
    assert float((torch.linalg.det(r1) - 1).abs().max()) < tol * 10
    torch.testing.assert_close(M.best_rotations(torch.zeros(2, 3, 3, dtype=dtype)), eye.expand(2, 3, 3))
    # batch shapes are kept
    assert M.best_rotations(s[:12].reshape(3, 4, 3, 3)).shape == (3, 4, 3, 3)


def _dense_arap(verts, base, f, norm="squared"):
    """Reference: loops over vertices and neighbours, torch.linalg.svd for each one-ring."""
    w = _dense_cotangent(base, f).clamp(min=0)
    nbrs = [torch.nonzero(_dense_uniform(base, f)[i] < 0).flatten().tolist() for i in range(len(base))]
    total = []
    for x in verts:
        e_sum = 0.0
        for i, nb in enumerate(nbrs):
            s = sum(w[i, j] * torch.outer(base[i] - base[j], x[i] - x[j]) for j in nb)
            rot = _svd_rotations(s[None])[0]
            for j in nb:
                sq = ((x[i] - x[j]) - rot @ (base[i] - base[j])).square().sum()
                e_sum = e_sum + w[i, j] * (sq if norm == "squared" else torch.sqrt(sq + 1e-8))
        total.append(e_sum)
    return torch.stack(total).mean()


@pytest.mark.parametrize("norm", ["squared", "l2"])
def test_arap_against_a_dense_reference(norm):
    v, f = _ico(1)
    base = v * torch.tensor([1.3, 1.0, 0.8], dtype=torch.float64)
    topo = M.MeshTopology.from_faces(f)
    g = torch.Generator().manual_seed(5)
    verts = base + 0.15 * torch.randn(2, *v.shape, dtype=torch.float64, generator=g)
    torch.testing.assert_close(M.arap_energy(verts, base, topo, norm=norm), _dense_arap(verts, base, f, norm))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_arap_is_zero_under_rigid_motion_and_positive_under_bending(dtype):
    v, f = _ico(3, dtype)
    topo = M.MeshTopology.from_faces(f)
    base = v * torch.tensor([1.2, 1.0, 0.9], dtype=dtype)
    rot, t = _random_rigid(dtype, 6)
    moved = torch.stack((base @ rot.T + t, base - t))
    wd = M.cotangent_weights(base, topo).clamp(min=0).repeat(2)
    e = base[topo.src] - base[topo.dst]
    scale = float((wd * e.square().sum(-1)).sum())  # the energy's size for a rotation of 180 degrees, / 4
    eps = 1e-12 if dtype == torch.float64 else 1e-6
    assert float(M.arap_energy(moved, base, topo)) < eps * scale
    # the one-ring rotations are the rigid rotation
    r = M.arap_rotations(moved, base, topo)
    torch.testing.assert_close(r[0], rot.expand(len(v), 3, 3), atol=1e-5 if dtype == torch.float32 else 1e-10, rtol=0)
    # unsquared: sqrt(0 + 1e-8) per directed edge, weighted
    torch.testing.assert_close(M.arap_energy(moved, base, topo, norm="l2"), (wd.double() * 1e-4).sum().to(dtype),
                               rtol=1e-3 if dtype == torch.float32 else 1e-7, atol=0)  # fmt: skip
    # bending (a fold about the plane y = 0), stretching and a non-uniform scale all cost energy
    fold = base.clone()
    top = fold[:, 1] > 0
    ang = math.radians(60)
    bend = torch.tensor([[1, 0, 0], [0, math.cos(ang), -math.sin(ang)], [0, math.sin(ang), math.cos(ang)]], dtype=dtype)
    fold[top] = fold[top] @ bend.T
    for shape in (fold, base * 1.5, base * torch.tensor([1.0, 2.0, 1.0], dtype=dtype)):
        assert float(M.arap_energy(shape[None], base, topo)) > 1e-3 * scale


def test_arap_batched_bases_and_checks():
    v, f = _ico(1)
    topo = M.MeshTopology.from_faces(f)
    bases = torch.stack((v, v * 1.1))
    g = torch.Generator().manual_seed(7)
    verts = bases + 0.1 * torch.randn(2, *v.shape, dtype=torch.float64, generator=g)
    both = M.arap_energy(verts, bases, topo)
    each = torch.stack([M.arap_energy(verts[i : i + 1], bases[i], topo) for i in range(2)]).mean()
    torch.testing.assert_close(both, each)
    with pytest.raises(ValueError, match="norm"):
        M.arap_energy(verts, v, topo, norm="l1")
    with pytest.raises(ValueError, match="base"):
        M.arap_energy(verts, torch.stack((v, v, v)), topo)
    with pytest.raises(ValueError, match="verts"):
        M.arap_energy(verts[:, :10], v, topo)
    with pytest.raises(ValueError, match="rotations"):
        M.arap_energy(verts, v, topo, rotations=torch.eye(3, dtype=torch.float64).expand(2, 5, 3, 3))
    with pytest.raises(ValueError, match="mode"):
        M.laplacian_energy(verts, topo, mode="mean")
    with pytest.raises(TypeError, match="verts"):
        M.laplacian_energy(verts.long(), topo)


def test_gradients():
    v, f = _ico(1)
    topo = M.MeshTopology.from_faces(f)
    base = v * torch.tensor([1.2, 1.0, 0.9], dtype=torch.float64)
    g = torch.Generator().manual_seed(8)
    x = (base + 0.1 * torch.randn(2, *v.shape, dtype=torch.float64, generator=g)).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: M.laplacian_energy(p, topo), (x,))
    assert torch.autograd.gradcheck(lambda p: M.laplacian_energy(p, topo, "cotangent", base=base), (x,))
    # squared ARAP: the rotations are recomputed at every perturbed input yet the detached-rotation
    # gradient matches, because they minimise the energy (its derivative in R is 0 there)
    assert torch.autograd.gradcheck(lambda p: M.arap_energy(p, base, topo), (x,))
    # unsquared: its gradient with the rotations held fixed
    rot = M.arap_rotations(x, base, topo)
    assert torch.autograd.gradcheck(lambda p: M.arap_energy(p, base, topo, norm="l2", rotations=rot), (x,))
    # no gradient reaches the base
    b = base.clone().requires_grad_()
    M.arap_energy(x, b, topo).backward()
    assert b.grad is None
