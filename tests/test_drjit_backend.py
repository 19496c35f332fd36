"""The "drjit" backend against the torch backend (the reference), plus its own checks.

Forward and gradients (random upstream gradients) for every mode combination, float64 tight and
float32 tolerant; float64 gradcheck on tiny meshes; z-buffer agreement; kernel caching; the LLVM
probe. Skipped with the probe's reason where Dr.Jit cannot run.
"""

from __future__ import annotations

import itertools
import math
import os

import pytest
import torch

import renderers
from renderers.backends.drjit import llvm as drjit_llvm

_STATUS = renderers.available().get("drjit", "unregistered")
pytestmark = pytest.mark.skipif(_STATUS != "available", reason=f"drjit backend: {_STATUS}")

TEXTURE_TYPES = ("surface", "vertex")
DIST_MODES = ("euclidean", "barycentric", "hard")
ALPHA_MODES = ("prod", "sum", "hard")
RGB_MODES = ("softmax", "hard")


def _rotation(seed: int) -> torch.Tensor:
    q = torch.randn(4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return renderers.cameras.quaternion_to_matrix(q)


def _icosphere(subdivisions: int):
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.7)
    return torch.tensor(m.vertices, dtype=torch.float64), torch.tensor(m.faces, dtype=torch.long)


def _project(verts: torch.Tensor, depth: float = 3.0, focal: float = 2.5) -> torch.Tensor:
    """Simple pinhole: camera x right, y down, z forward, at distance ``depth``; NDC unmirrored."""
    x, y, z = verts[..., 0], -verts[..., 1], depth - verts[..., 2]
    return torch.stack((focal * x / z, -focal * y / z, z), -1)


def scene(batch: int, dtype: torch.dtype, seed: int = 0, subdivisions: int = 1, extra: int = 6) -> torch.Tensor:
    """(B, F, 3, 3): a rotated icosphere plus ``extra`` random triangles (overlapping, both
    windings, some outside near/far or behind the camera)."""
    verts, faces = _icosphere(subdivisions)
    g = torch.Generator().manual_seed(seed)
    out = []
    for b in range(batch):
        fv = _project(verts @ _rotation(seed * 31 + b).T)[faces]
        tri = torch.rand(extra, 3, 3, generator=g, dtype=torch.float64)
        tri[..., :2] = tri[..., :2] * 1.6 - 0.8
        tri[..., 2] = 1.5 + 3 * tri[..., 2]
        if extra >= 3:
            tri[0, :, 2] = 0.5  # nearer than near: alpha only
            tri[1, 0, 2] = -1.0  # a corner behind the camera: skipped everywhere
        out.append(torch.cat((fv, tri), 0))
    return torch.stack(out).to(dtype)


def textures_for(fv: torch.Tensor, texture_type: str, r: int = 3, seed: int = 1) -> torch.Tensor:
    b, f = fv.shape[:2]
    t = r * r if texture_type == "surface" else 3
    return torch.rand(b, f, t, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64).to(fv.dtype)


def _run(renderer, fv, tex, settings, upstream):
    a = fv.clone().requires_grad_(True)
    t = tex.clone().requires_grad_(True)
    out = renderers.rasterize(a, t, settings, renderer=renderer)
    ga, gt = torch.autograd.grad((out * upstream).sum(), (a, t), allow_unused=True)
    ga = torch.zeros_like(a) if ga is None else ga
    gt = torch.zeros_like(t) if gt is None else gt
    return out.detach(), ga, gt


def _rel(x: torch.Tensor, y: torch.Tensor) -> float:
    return float((x - y).norm() / y.norm().clamp(min=1e-30))


MODES = list(itertools.product(TEXTURE_TYPES, DIST_MODES, ALPHA_MODES, RGB_MODES))


@pytest.mark.parametrize("texture_type,dist_mode,alpha_mode,rgb_mode", MODES)
def test_matches_torch_float64(texture_type, dist_mode, alpha_mode, rgb_mode):
    fv = scene(2, torch.float64)
    tex = textures_for(fv, texture_type)
    s = renderers.RasterSettings(
        image_size=(24, 32), sigma=1e-3, gamma=1e-2, dist_mode=dist_mode, alpha_mode=alpha_mode,
        rgb_mode=rgb_mode, texture_type=texture_type, background=(0.2, 0.3, 0.4),
        double_sided=(dist_mode == "barycentric"),
    )  # fmt: skip
    up = torch.randn(2, 4, 24, 32, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    ref = _run("torch", fv, tex, s, up)
    got = _run("drjit", fv, tex, s, up)
    torch.testing.assert_close(got[0], ref[0], atol=1e-12, rtol=1e-12)
    for g, r in zip(got[1:], ref[1:]):
        torch.testing.assert_close(g, r, atol=1e-9 * max(1.0, float(r.abs().max())), rtol=1e-9)


@pytest.mark.parametrize(
    "texture_type,rgb_mode,double_sided", list(itertools.product(TEXTURE_TYPES, RGB_MODES, (False, True)))
)
def test_matches_torch_float32(texture_type, rgb_mode, double_sided):
    fv = scene(2, torch.float32, seed=3, subdivisions=2)
    tex = textures_for(fv, texture_type, r=4)
    s = renderers.RasterSettings(
        image_size=(40, 48), sigma=1e-4, gamma=1e-3, rgb_mode=rgb_mode, texture_type=texture_type,
        double_sided=double_sided,
    )  # fmt: skip
    up = torch.randn(2, 4, 40, 48, generator=torch.Generator().manual_seed(8))
    ref = _run("torch", fv, tex, s, up)
    got = _run("drjit", fv, tex, s, up)
    diff = (got[0] - ref[0]).abs()
    # float32: the softmax multiplies depth rounding by 1/gamma, and texels may flip where w'R
    # sits on an integer (spec, "Precision"); allow a few such pixels.
    assert float((diff > 1e-4).float().mean()) < 5e-3, float(diff.max())
    assert float(diff[:, 3].max()) < 1e-5
    assert _rel(got[1], ref[1]) < 2e-3
    assert _rel(got[2], ref[2]) < 2e-3


def test_non_square_background_and_batch():
    fv = scene(3, torch.float64, seed=5)
    tex = textures_for(fv, "vertex")
    for size in ((17, 40), (40, 17)):
        s = renderers.RasterSettings(image_size=size, sigma=3e-4, gamma=3e-3, texture_type="vertex",
                                     background=(1.0, 0.5, 0.0))  # fmt: skip
        up = torch.randn(3, 4, *size, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
        ref = _run("torch", fv, tex, s, up)
        got = _run("drjit", fv, tex, s, up)
        for g, r in zip(got, ref):
            torch.testing.assert_close(g, r, atol=1e-9 * max(1.0, float(r.abs().max())), rtol=1e-9)


def _tiny(dtype=torch.float64):
    """3 overlapping triangles (two front-facing, one back-facing) inside an 8x8 image, with
    corners placed so that no pixel centre sits within finite-difference reach of a kink."""
    fv = torch.tensor(
        [
            [[-0.613, -0.517, 2.0], [0.537, -0.391, 2.5], [-0.117, 0.641, 3.0]],
            [[-0.283, -0.659, 2.2], [0.673, 0.091, 1.8], [-0.529, 0.377, 2.6]],
            [[0.551, 0.487, 2.4], [-0.433, 0.569, 2.1], [0.061, -0.313, 2.9]],
        ],
        dtype=dtype,
    )
    return fv.unsqueeze(0)


@pytest.mark.parametrize(
    "dist_mode,alpha_mode,rgb_mode,texture_type",
    [
        ("euclidean", "prod", "softmax", "vertex"),
        ("euclidean", "sum", "softmax", "surface"),
        ("barycentric", "prod", "softmax", "vertex"),
        ("euclidean", "prod", "hard", "vertex"),
        ("hard", "hard", "softmax", "vertex"),
    ],
)
def test_gradcheck_float64(dist_mode, alpha_mode, rgb_mode, texture_type):
    fv = _tiny()
    tex = textures_for(fv, texture_type, r=2, seed=4)
    s = renderers.RasterSettings(
        image_size=8, sigma=1e-2, gamma=3e-3, dist_mode=dist_mode, alpha_mode=alpha_mode, rgb_mode=rgb_mode,
        texture_type=texture_type, double_sided=True,
    )  # fmt: skip

    def f(a, t):
        return renderers.rasterize(a, t, s, renderer="drjit")

    assert torch.autograd.gradcheck(
        f, (fv.clone().requires_grad_(), tex.clone().requires_grad_()), eps=1e-6, atol=1e-5, rtol=1e-4
    )


def test_second_backward_with_retained_graph():
    fv = _tiny().requires_grad_()
    tex = textures_for(fv, "vertex").requires_grad_()
    s = renderers.RasterSettings(image_size=8, sigma=1e-2, gamma=1e-2, texture_type="vertex")
    out = renderers.rasterize(fv, tex, s, renderer="drjit")
    (g1,) = torch.autograd.grad(out.sum(), fv, retain_graph=True)
    (g2,) = torch.autograd.grad(out.sum(), fv)
    torch.testing.assert_close(g1, g2, atol=1e-12, rtol=1e-12)


@pytest.mark.parametrize("double_sided", (False, True))
def test_zbuffer_matches_torch(double_sided):
    fv = scene(2, torch.float64, seed=11)
    s = renderers.RasterSettings(image_size=(30, 34), double_sided=double_sided)
    d_ref, i_ref = renderers.zbuffer(fv, s, renderer="torch")
    d, i = renderers.zbuffer(fv, s, renderer="drjit")
    assert i.dtype == torch.int64 and d.dtype == torch.float64
    assert torch.equal(i, i_ref)
    torch.testing.assert_close(d, d_ref, atol=1e-12, rtol=1e-12)
    assert int((i >= 0).sum()) > 100


def test_no_new_kernels_for_new_scalars():
    """sigma, gamma, image size and batch size enter as opaque values / array sizes."""
    import drjit as dr

    def render(batch, size, sigma, gamma):
        fv = scene(batch, torch.float32, seed=batch).requires_grad_()
        tex = textures_for(fv, "surface").requires_grad_()
        s = renderers.RasterSettings(image_size=size, sigma=sigma, gamma=gamma)
        renderers.rasterize(fv, tex, s, renderer="drjit").sum().backward()

    render(2, 24, 1e-4, 1e-4)
    render(1, 16, 2e-4, 5e-4)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history_clear()
        render(3, (20, 28), 3e-4, 2e-3)
        compiled = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert compiled == [], [(k.get("size"), k.get("operation_count"), str(k.get("ir", ""))[:0]) for k in compiled]


def test_probe_reports_llvm():
    result = drjit_llvm.probe()
    assert result.ok, result.message
    assert result.llvm_version[0] >= drjit_llvm.MIN_LLVM_MAJOR
    assert renderers.get("drjit").llvm_version == result.llvm_version


def test_probe_rejects_old_or_missing_llvm():
    env = dict(os.environ)
    env["DRJIT_LIBLLVM_PATH"] = "/nonexistent/libLLVM-19.so"
    bad = drjit_llvm.run_probe(env)
    assert not bad.ok and "fix: apt-get install libllvm19" in bad.message
    old = next((p for p in ("/usr/lib/x86_64-linux-gnu/libLLVM-15.so", "/usr/lib/llvm-14/lib/libLLVM-14.so")
                if os.path.exists(p)), None)  # fmt: skip
    if old is not None:
        env["DRJIT_LIBLLVM_PATH"] = old
        res = drjit_llvm.run_probe(env)
        assert not res.ok and "DRJIT_LIBLLVM_PATH" in res.message, res


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    """drjit on CUDA against drjit on the CPU (float32), or, where the LLVM backend is missing
    (a GPU machine without libLLVM), against the torch backend on the CPU in float64."""
    on_cpu = "cpu" in renderers.get("drjit").devices
    dtype, tol = (torch.float32, 1e-3) if on_cpu else (torch.float64, 1e-7)
    fv = scene(2, dtype, seed=2)
    tex = textures_for(fv, "surface")
    s = renderers.RasterSettings(image_size=32, sigma=1e-4, gamma=1e-3)
    up = torch.randn(2, 4, 32, 32, dtype=dtype)
    cpu = _run("drjit" if on_cpu else "torch", fv, tex, s, up)
    gpu = _run("drjit", fv.cuda(), tex.cuda(), s, up.cuda())
    assert float((gpu[0].cpu() - cpu[0]).abs().max()) < tol
    assert _rel(gpu[1].cpu(), cpu[1]) < tol and _rel(gpu[2].cpu(), cpu[2]) < tol


def test_float64_is_computed_in_float64():
    fv = _tiny()
    s = renderers.RasterSettings(image_size=8, sigma=1e-2, gamma=1e-2, texture_type="vertex")
    out = renderers.rasterize(fv, textures_for(fv, "vertex"), s, renderer="drjit")
    assert out.dtype == torch.float64 and out.shape == (1, 4, 8, 8)
    assert math.isfinite(float(out.sum()))


@pytest.mark.skipif(_STATUS != "available" or "cpu" not in renderers.get("drjit").devices,
                    reason="needs drjit's CPU (LLVM) backend")
def test_backward_on_another_thread():
    """torch runs CUDA backward passes on a worker thread of its own: forwards on this thread and
    backwards on one persistent other thread must work (Dr.Jit scopes per hand-over) and give the
    gradients of a same-thread backward."""
    import queue
    import threading

    jobs, results = queue.Queue(), queue.Queue()

    def worker():
        while (job := jobs.get()) is not None:
            try:
                results.put(job())
            except Exception as e:  # reported to the test thread
                results.put(e)

    threading.Thread(target=worker, daemon=True).start()
    try:
        modes = (dict(rgb_mode="hard"), dict(dist_mode="barycentric", alpha_mode="sum", double_sided=True), dict(),
                 dict(texture_type="vertex"), dict(rgb_mode="hard", texture_type="vertex"))  # fmt: skip
        for rep, mode, dtype in itertools.product(range(3), modes, (torch.float64, torch.float32)):
            # (later rounds reuse cached scalars and recorded phases)
            s = renderers.RasterSettings(image_size=(13, 17), sigma=2e-3, gamma=2e-2, **mode)
            fv = scene(1, dtype, seed=rep)
            tex = textures_for(fv, s.texture_type)
            up = torch.randn(1, 4, 13, 17, dtype=torch.float64, generator=torch.Generator().manual_seed(rep)).to(dtype)
            here = _run("drjit", fv, tex, s, up)
            a, t = fv.clone().requires_grad_(True), tex.clone().requires_grad_(True)
            out = renderers.rasterize(a, t, s, renderer="drjit")
            jobs.put(lambda out=out, a=a, t=t, up=up: torch.autograd.grad((out * up).sum(), (a, t), allow_unused=True))
            got = results.get(timeout=120)
            if isinstance(got, Exception):
                raise got
            for g, h, what in zip(got, here[1:], ("d/d face_vertices", "d/d textures")):
                g = torch.zeros_like(h) if g is None else g
                assert _rel(g, h) < (1e-12 if dtype == torch.float64 else 1e-5), (mode, dtype, what)
    finally:
        jobs.put(None)
