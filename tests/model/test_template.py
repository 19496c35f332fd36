"""Template meshes: icosphere, star-shape test, icosphere fitting, mirror symmetry and the half parametrisation."""

import numpy as np
import pytest
import torch
import trimesh

from vmr import shapes
from vmr.model import template as T


@pytest.fixture(scope="module")
def ico():
    return T.icosphere_template(3)


def test_icosphere_template_sizes_and_frame(ico):
    assert (ico.num_vertices, ico.num_faces) == (642, 1280)
    assert ico.vertices.dtype == torch.float32 and ico.faces.dtype == torch.int64
    torch.testing.assert_close(ico.vertices.norm(dim=1), torch.ones(642), atol=1e-6, rtol=0)
    # faces counter-clockwise seen from outside: normals point away from the origin
    tri = ico.vertices[ico.faces]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert bool(((n * tri.mean(1)).sum(-1) > 0).all())


def test_symmetry_pairs_are_exact_mirrors(ico):
    sym = ico.symmetry
    v = ico.vertices
    idx = torch.arange(ico.num_vertices)
    assert torch.equal(sym.mirror[sym.mirror], idx)  # an involution
    torch.testing.assert_close(v[sym.mirror], v * torch.tensor([-1.0, 1.0, 1.0]), atol=0, rtol=0)
    assert torch.equal(sym.centre, sym.mirror == idx)
    assert bool((v[sym.centre, 0] == 0).all()) and int(sym.centre.sum()) > 0
    # independent half: every centre vertex and exactly one vertex of each pair, the x > 0 one
    n_centre = int(sym.centre.sum())
    assert sym.num_half == n_centre + (ico.num_vertices - n_centre) // 2
    half = set(sym.half_index.tolist())
    assert all(i in half for i in idx[sym.centre].tolist())
    for i in idx[~sym.centre].tolist():
        assert (i in half) != (int(sym.mirror[i]) in half)
    assert bool((v[sym.half_index, 0] >= 0).all())


def test_expand_symmetric_gives_symmetric_shapes(ico):
    sym = ico.symmetry
    torch.manual_seed(0)
    half = torch.randn(4, sym.num_half, 3, dtype=torch.float64, requires_grad=True)
    full = T.expand_symmetric(half, sym)
    assert full.shape == (4, ico.num_vertices, 3)
    # mirroring the shape gives the same shape; centre vertices sit on x = 0
    torch.testing.assert_close(T.mirror_vertices(full, sym), full, atol=0, rtol=0)
    assert bool((full[:, sym.centre, 0] == 0).all())
    # the independent vertices keep their values except x of the centre ones
    kept = half.detach().clone()
    kept[:, sym.centre[sym.half_index], 0] = 0
    torch.testing.assert_close(T.half_of(full, sym), kept, atol=0, rtol=0)
    # the template round-trips, and gradients reach the half (pairs counted twice)
    torch.testing.assert_close(T.expand_symmetric(T.half_of(ico.vertices[None], sym), sym)[0], ico.vertices)
    full.sum().backward()
    count = torch.zeros(sym.num_half).index_add(0, sym.expand_index, torch.ones(ico.num_vertices))
    expected = count[:, None].expand(-1, 3).clone()
    expected[:, 0] = torch.zeros(sym.num_half).index_add(0, sym.expand_index, sym.x_sign)
    torch.testing.assert_close(half.grad[0].float(), expected)


def test_expand_symmetric_rejects_bad_shapes(ico):
    with pytest.raises(ValueError, match="half"):
        T.expand_symmetric(torch.zeros(2, ico.num_vertices, 3), ico.symmetry)
    with pytest.raises(TypeError, match="half"):
        T.expand_symmetric(np.zeros((2, ico.symmetry.num_half, 3)), ico.symmetry)


def _overhang(amount=2.5):
    """A symmetric (x -> -x) sphere whose top is sheared toward +z: the overhang hides vertices."""
    m = trimesh.creation.icosphere(3)
    v = m.vertices.copy()
    v[:, 2] += amount * np.clip(v[:, 1], 0, None) ** 3
    return v, np.asarray(m.faces)


def _dumbbell():
    a = trimesh.creation.icosphere(2).apply_translation([2.0, 0, 0])
    b = trimesh.creation.icosphere(2).apply_translation([-2.0, 0, 0])
    m = trimesh.util.concatenate([a, b])
    return m.vertices, m.faces


def test_star_shaped_meshes_pass():
    ico = trimesh.creation.icosphere(3)
    T.check_star_shaped(ico.vertices, ico.faces)
    bean_v, bean_f, _ = shapes.default_target(3)
    T.check_star_shaped(bean_v, bean_f)  # star-shaped by construction (radial displacement)


@pytest.mark.parametrize("mesh", [_overhang, _dumbbell])
def test_non_star_shaped_meshes_are_rejected(mesh):
    v, f = mesh()
    with pytest.raises(ValueError, match="not star-shaped"):
        T.check_star_shaped(v, f)
    with pytest.raises(ValueError, match="not star-shaped"):
        T.template_from_mesh(v, f)


def test_folded_projection_is_rejected():
    # every vertex ray is clear, but faces wound clockwise fold the radial projection
    m = trimesh.creation.icosphere(2)
    with pytest.raises(ValueError, match="clockwise"):
        T.check_star_shaped(m.vertices, np.asarray(m.faces)[:, ::-1])


def test_ray_hits_match_a_sphere():
    m = trimesh.creation.icosphere(4)
    torch.manual_seed(1)
    d = torch.randn(50, 3, dtype=torch.float64).numpy()
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = T.ray_hits(np.zeros(3), d, m.vertices, m.faces)
    # one surface crossing per ray from the centre (several faces where it passes an edge), inside the sphere
    for t in hits:
        assert len(t) >= 1 and np.ptp(t) < 1e-9
        assert 0.99 < t[0] <= 1.0 + 1e-12
    # from outside, a ray through the centre crosses twice, at 2 - r and 2 + r
    far = T.ray_hits(np.array([0, 0, 2.0]), np.array([[0, 0, -1.0]]), m.vertices, m.faces)[0]
    assert np.isclose(far.min(), 1.0, atol=1e-9) and np.isclose(far.max(), 3.0, atol=1e-9)


def _on_surface(points, v, f, tol=1e-7):
    """(N,) bool: each point lies on some triangle (plane distance and barycentrics within tol)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = []
    for p in points:
        dist = ((p - a) * n).sum(1)
        q = p - dist[:, None] * n
        area = np.cross(b - a, c - a)
        w0 = (np.cross(c - b, q - b) * area).sum(1)
        w1 = (np.cross(a - c, q - c) * area).sum(1)
        w2 = (np.cross(b - a, q - a) * area).sum(1)
        total = (area * area).sum(1)
        inside = (w0 >= -tol * total) & (w1 >= -tol * total) & (w2 >= -tol * total)
        out.append(bool((inside & (np.abs(dist) < tol)).any()))
    return np.array(out)


def test_fit_icosphere_to_a_non_star_shaped_mesh():
    v, f = _overhang()
    fitted = T.fit_icosphere_to(v, f, subdivisions=3)
    assert (fitted.num_vertices, fitted.num_faces) == (642, 1280)
    again = T.fit_icosphere_to(trimesh.Trimesh(v, f, process=False))  # a mesh object works too
    torch.testing.assert_close(again.vertices, fitted.vertices)
    assert fitted.symmetry is not None
    T.check_star_shaped(fitted.vertices, fitted.faces, centre=np.zeros(3))
    # rebuild the fit: icosphere directions from the mesh's centroid (x = 0), farthest hit of each ray
    ico_dirs = trimesh.creation.icosphere(3).vertices
    mesh_centre = T.surface_centroid(v, f)
    mesh_centre[0] = 0.0
    hits = T.ray_hits(mesh_centre, ico_dirs, v, f)
    assert any(np.ptp(t) > 1e-6 for t in hits)  # some rays cross the surface more than once
    placed = mesh_centre + ico_dirs * np.array([t.max() for t in hits])[:, None]
    assert _on_surface(placed, v, f, tol=1e-6).all()
    # the template is that surface re-centred at its own centroid
    expected = placed - T.surface_centroid(placed, fitted.faces.numpy())
    np.testing.assert_allclose(fitted.vertices.double().numpy(), expected, atol=1e-5)


def test_fit_icosphere_to_rejects_a_mesh_around_no_centre():
    v, f = _dumbbell()
    with pytest.raises(ValueError, match="miss the mesh"):
        T.fit_icosphere_to(v, f)


def test_asymmetric_mesh_needs_symmetric_false():
    v, f, _ = shapes.default_target(3)
    with pytest.raises(ValueError, match="not mirror-symmetric"):
        T.template_from_mesh(v, f)
    t = T.template_from_mesh(v, f, symmetric=False)
    assert t.symmetry is None and t.num_vertices == len(v)
    # re-centred at the surface centroid
    np.testing.assert_allclose(T.surface_centroid(t.vertices.numpy(), t.faces.numpy()), 0, atol=1e-6)


def test_load_template_from_files(tmp_path):
    v, f = _overhang()
    path = tmp_path / "overhang.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    with pytest.raises(ValueError, match="not star-shaped"):
        T.load_template(path)
    fitted = T.load_template(path, fit="icosphere")
    assert fitted.num_vertices == 642
    ico_path = tmp_path / "ico.ply"
    m = trimesh.creation.icosphere(2)
    trimesh.Trimesh(m.vertices * 0.5 + [0, 0.3, 0], m.faces, process=False).export(ico_path)
    t = T.load_template(ico_path)
    assert t.num_vertices == len(m.vertices) and t.symmetry is not None
    torch.testing.assert_close(t.vertices.norm(dim=1), torch.full((len(m.vertices),), 0.5), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="fit"):
        T.load_template(ico_path, fit="project")


def test_bad_template_arguments():
    with pytest.raises(ValueError, match="subdivisions"):
        T.icosphere_template(-1)
    with pytest.raises(ValueError, match="vertices"):
        T.template_from_mesh(np.zeros((5, 2)), np.zeros((4, 3), dtype=int))
    with pytest.raises(ValueError, match="faces"):
        T.template_from_mesh(np.random.rand(6, 3), np.full((4, 3), 9))


def test_package_import_is_light():
    import subprocess
    import sys

    heavy = "('torch', 'trimesh', 'scipy', 'renderers')"
    code = f"import sys, vmr.model; print(sorted(m for m in {heavy} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
