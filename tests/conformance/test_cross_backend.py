"""Every backend against the torch reference (and torch against the dense formulation):
the same inputs give the same image and the same gradients under a random upstream gradient."""

import itertools

import pytest
import torch
import trimesh

import renderers
from renderers.backends.torch.dense import dense_rasterize
from tests.helpers import DEVICE, TOLERANCES, random_soup, random_textures, rasterize, rgba_and_grads

ALL_MODES = [
    dict(dist_mode=d, alpha_mode=a, rgb_mode=r, texture_type=t, double_sided=ds)
    for d, a, r, t, ds in itertools.product(
        ("euclidean", "barycentric", "hard"), ("prod", "sum", "hard"), ("softmax", "hard"), ("surface", "vertex"),
        (False, True),
    )
]  # fmt: skip


def _ids(m):
    return "-".join(str(v) for v in m.values())


def _report(name, a, b):
    err = (a - b).abs()
    scale = b.abs().max().clamp(min=1e-30)
    return f"{name}: max abs {float(err.max()):.3e}, max rel {float(err.max() / scale):.3e}"


def _compare(backend, fv, tex, settings, reference="torch"):
    g = torch.Generator().manual_seed(7)
    b, _, h, w = fv.shape[0], 4, settings.height, settings.width
    upstream = torch.randn(b, 4, h, w, generator=g, dtype=fv.dtype)
    got = rgba_and_grads(backend, fv, tex, settings, upstream)
    if reference == "dense":
        a = fv.detach().clone().requires_grad_(True)
        t = tex.detach().clone().requires_grad_(True)
        out = dense_rasterize(a, t, settings)
        (out * upstream).sum().backward()
        ref = (out.detach(), a.grad if a.grad is not None else torch.zeros_like(a),
               t.grad if t.grad is not None else torch.zeros_like(t))  # fmt: skip
    else:
        ref = rgba_and_grads(reference, fv, tex, settings, upstream)
    return got, ref


@pytest.mark.parametrize("mode", ALL_MODES, ids=_ids)
def test_agrees_with_torch_float64(backend, mode):
    settings = renderers.RasterSettings(image_size=(13, 17), sigma=2e-3, gamma=2e-2, **mode)
    fv = random_soup(b=2, f=7, seed=4)
    tex = random_textures(fv, settings)
    ref_name = "dense" if backend == "torch" else "torch"
    (o, gv, gt), (ro, rgv, rgt) = _compare(backend, fv, tex, settings, ref_name)
    fwd_tol, grad_tol = TOLERANCES[torch.float64]
    msg = "; ".join((_report("rgba", o, ro), _report("d/dverts", gv, rgv), _report("d/dtex", gt, rgt)))
    assert (o - ro).abs().max() <= fwd_tol, msg
    assert (gv - rgv).abs().max() <= grad_tol * max(1.0, float(rgv.abs().max())), msg
    assert (gt - rgt).abs().max() <= grad_tol * max(1.0, float(rgt.abs().max())), msg


@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex"), dict(rgb_mode="hard"),
                                  dict(dist_mode="barycentric", alpha_mode="sum", double_sided=True)], ids=_ids)  # fmt: skip
def test_agrees_with_torch_float32(backend, mode):
    """float32 at gamma = 1e-2, where a correct float32 implementation stays within ~1e-6."""
    if backend == "torch":
        pytest.skip("torch is the reference; its float32 path is covered by the sphere test below")
    settings = renderers.RasterSettings(image_size=(16, 16), sigma=2e-3, gamma=1e-2, **mode)
    fv = random_soup(b=2, f=8, seed=9, dtype=torch.float32)
    tex = random_textures(fv, settings)
    (o, gv, gt), (ro, rgv, rgt) = _compare(backend, fv, tex, settings)
    fwd_tol, grad_tol = TOLERANCES[torch.float32]
    msg = "; ".join((_report("rgba", o, ro), _report("d/dverts", gv, rgv), _report("d/dtex", gt, rgt)))
    assert (o - ro).abs().max() <= fwd_tol, msg
    assert (gv - rgv).abs().max() <= grad_tol * float(rgv.abs().max()), msg
    assert (gt - rgt).abs().max() <= grad_tol * float(rgt.abs().max()), msg


def _sphere_scene(dtype, batch=2, size=48):
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    v = torch.tensor(m.vertices, dtype=dtype)
    f = torch.tensor(m.faces)
    g = torch.Generator().manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(batch, 4, generator=g, dtype=dtype), dim=-1)
    p = renderers.cameras.weak_perspective(v.expand(batch, -1, -1), torch.ones(batch, dtype=dtype),
                                           torch.zeros(batch, 2, dtype=dtype), q, z_offset=3.0)  # fmt: skip
    fv = renderers.face_vertices(p, f)
    settings = renderers.RasterSettings(image_size=size, sigma=1e-4, gamma=1e-4)
    tex = torch.rand(batch, f.shape[0], 36, 3, generator=g, dtype=dtype)
    return fv, tex, settings


def test_sphere_small_gamma_float32_against_float64(backend):
    """At gamma = 1e-4 float32 differs from float64 by up to ~3e-4 on a few percent of pixels
    (spec precision note); a wrong term shows as errors of order 1e-1."""
    fv64, tex64, settings = _sphere_scene(torch.float64)
    ref = rasterize(fv64, tex64, settings, renderer="torch")
    out = rasterize(fv64.float(), tex64.float(), settings, renderer=backend).double()
    err = (out - ref).abs().flatten()
    assert float(torch.quantile(err, 0.95)) < 1e-4, float(torch.quantile(err, 0.95))
    assert float(err.max()) < 2e-2, float(err.max())
    out64 = rasterize(fv64, tex64, settings, renderer=backend)
    assert float((out64 - ref).abs().max()) < 1e-8


@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex", rgb_mode="hard")], ids=_ids)
def test_device_agrees_with_cpu_float32(backend, mode):
    """On a GPU (VMR_TEST_DEVICE=cuda), every backend agrees with the CPU torch reference in float32."""
    if DEVICE.type == "cpu":
        pytest.skip("VMR_TEST_DEVICE is cpu; run with VMR_TEST_DEVICE=cuda on a GPU machine")
    fv, tex, settings = _sphere_scene(torch.float32)
    settings = settings.replace(gamma=1e-2, **mode)
    g = torch.Generator().manual_seed(3)
    if settings.texture_type == "vertex":
        tex = torch.rand(fv.shape[0], fv.shape[1], 3, 3, generator=g)
    upstream = torch.randn(fv.shape[0], 4, settings.height, settings.width, generator=g)
    o, gv, gt = rgba_and_grads(backend, fv, tex, settings, upstream)
    a = fv.clone().requires_grad_(True)
    t = tex.clone().requires_grad_(True)
    ref = renderers.rasterize(a, t, settings, renderer="torch")
    (ref * upstream).sum().backward()
    assert float((o - ref.detach()).abs().max()) < 2e-4
    assert float((gv - a.grad).abs().max()) <= 2e-3 * float(a.grad.abs().max())
