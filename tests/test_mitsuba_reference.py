"""Soft silhouettes against Mitsuba 3's physically based coverage (renderers.reference.mitsuba).

As sigma -> 0, every available backend's alpha, supersampled k x k (rendered at k*S, average-pooled
by k), converges to the box-filtered coverage Mitsuba renders; and the vertex gradient of a
silhouette loss points the way of Mitsuba's unbiased ``direct_projective`` gradient. The default
(fast) tests use a small icosphere; ``-m slow`` adds larger images and the spot cow.
Run with ``-s`` to see the tables.
"""

from __future__ import annotations

import os

import pytest
import torch
import torch.nn.functional as Fn

import renderers
from renderers import reference

_STATUS = reference.available()
pytestmark = pytest.mark.skipif(_STATUS != "available", reason=f"mitsuba reference: {_STATUS}")
COW = "/work/shared/data/cow_mesh/cow.obj"
BACKENDS = [name for name, status in renderers.available().items() if status == "available"]


def _mesh(name: str, subdivisions: int = 2):
    trimesh = pytest.importorskip("trimesh")
    if name == "cow":
        if not os.path.exists(COW):
            pytest.skip(f"{COW} is absent (the shared data folder is not mounted)")
        m = trimesh.load(COW, force="mesh", process=False)
    else:
        m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.7)
    return torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces, dtype=torch.long)


def _camera(size: int):
    eye = torch.tensor([[1.2, 0.6, 2.4]])
    at = torch.tensor([[0.0, 0.1, 0.0]])
    return renderers.cameras.PerspectiveCamera.look_at(eye, at, 35.0, (size, size))


def soft_alpha(renderer, verts, faces, size, k, sigma):
    """(S, S) alpha rendered at k*S with the same camera and average-pooled by k."""
    fv = renderers.face_vertices(_camera(k * size).transform(verts[None]), faces)
    tex = torch.ones(1, faces.shape[0], 3, 3, dtype=verts.dtype)
    s = renderers.RasterSettings(image_size=k * size, sigma=sigma, texture_type="vertex")
    alpha = renderers.rasterize(fv, tex, s, renderer=renderer)[:, 3:]
    return Fn.avg_pool2d(alpha, k)[0, 0]


def convergence_table(renderer, verts, faces, coverage, size, sigmas, ks):
    table = {}
    with torch.no_grad():
        for sigma in sigmas:
            for k in ks:
                table[sigma, k] = float((soft_alpha(renderer, verts, faces, size, k, sigma) - coverage).abs().mean())
    return table


def _print_table(title, table, sigmas, ks, noise):
    print(f"\n{title}: mean |alpha - coverage| (Mitsuba per-pixel noise of one seed ~{noise:.4f})")
    print("  sigma    " + "".join(f"k={k:<9d}" for k in ks))
    for sigma in sigmas:
        print(f"  {sigma:7.0e}  " + "".join(f"{table[sigma, k]:<11.5f}" for k in ks))


def _check_convergence(mesh, size, spp, sigmas, ks, subdivisions=2):
    verts, faces = _mesh(mesh, subdivisions)
    cov = reference.render_coverage(verts, faces, _camera(size), spp=spp)
    assert cov.image_noise < 0.01
    for name in BACKENDS:
        table = convergence_table(name, verts, faces, cov.image, size, sigmas, ks)
        _print_table(f"{mesh} {size}x{size} {name}", table, sigmas, ks, cov.image_noise)
        finest = table[sigmas[-1], ks[-1]]
        assert finest < table[sigmas[0], ks[0]] / 3, (name, table)
        for a, b in zip(ks, ks[1:]):  # at the smallest sigma, supersampling helps
            assert table[sigmas[-1], b] < table[sigmas[-1], a], (name, table)
        assert finest < 4 * cov.image_noise + 2e-3, (name, table)


def _check_gradient(mesh, size, spp, k, sigma, min_cos, subdivisions=2):
    """Loss sum((alpha - target)^2), target = Mitsuba coverage of the mesh scaled and moved."""
    verts, faces = _mesh(mesh, subdivisions)
    cam = _camera(size)
    target = reference.render_coverage(verts * 1.08 + torch.tensor([0.05, -0.03, 0.0]), faces, cam, spp=spp).image
    image = reference.render_coverage(verts, faces, cam, spp=spp).image
    ref = reference.render_coverage(verts, faces, cam, spp=spp, image_grad=2 * (image - target))
    print(f"\n{mesh} {size}x{size}: Mitsuba gradient relative noise (one seed) {ref.grad_noise:.3f}")
    for name in BACKENDS:
        v = verts.clone().requires_grad_(True)
        alpha = soft_alpha(name, v, faces, size, k, sigma)
        ((alpha - target) ** 2).sum().backward()
        cos = reference.cosine_similarity(v.grad, ref.vertex_grad)
        ratio = float(v.grad.norm() / ref.vertex_grad.norm())
        print(f"  {name}: k={k} sigma={sigma:.0e}: cosine {cos:.4f}, |grad| ratio {ratio:.3f}")
        assert cos > min_cos, (name, cos)


def test_coverage_converges_icosphere():
    _check_convergence("sphere", 32, 128, (1e-4, 1e-5, 1e-6), (1, 2, 4))


def test_gradient_direction_icosphere():
    _check_gradient("sphere", 32, 256, 8, 1e-5, 0.9)


@pytest.mark.slow
def test_coverage_converges_icosphere_large():
    _check_convergence("sphere", 64, 256, (1e-3, 1e-4, 1e-5, 1e-6), (1, 2, 4, 8), subdivisions=3)


@pytest.mark.slow
def test_coverage_converges_cow():
    _check_convergence("cow", 64, 256, (1e-4, 1e-5, 1e-6), (1, 2, 4, 8))


@pytest.mark.slow
def test_gradient_direction_icosphere_large():
    _check_gradient("sphere", 48, 256, 8, 1e-5, 0.9, subdivisions=3)


@pytest.mark.slow
def test_gradient_direction_cow():
    _check_gradient("cow", 48, 256, 8, 1e-5, 0.9)


def test_camera_matches_rasterizer_orientation():
    """Hard coverage at 4x4 supersampling agrees with Mitsuba; a mirrored image would not."""
    verts, faces = _mesh("sphere")
    verts = verts + torch.tensor([0.25, 0.15, 0.0])  # off-centre, so that mirroring shows
    cov = reference.render_coverage(verts, faces, _camera(24), spp=64)
    alpha = soft_alpha(BACKENDS[0], verts, faces, 24, 4, 1e-7)
    err = float((alpha - cov.image).abs().mean())
    assert err < 0.01
    assert float((alpha.flip(1) - cov.image).abs().mean()) > 5 * err
    assert float((alpha.flip(0) - cov.image).abs().mean()) > 5 * err


def test_rejects_unsupported_intrinsics():
    verts, faces = _mesh("sphere")
    cam = _camera(16)
    K = cam.K.clone()
    K[0, 0, 2] += 1.0
    with pytest.raises(ValueError, match="principal point"):
        reference.render_coverage(verts, faces, K=K[0], R=cam.R[0], t=cam.t[0], image_size=(16, 16))
