"""The torch backend's hand-written backward (``renderers/backends/torch/function.py``) against the
autograd reference path (``raster.rasterize_autograd``) on the same inputs: the same forward (to the
last bit or two: vectorised exp/log kernels round the last bit by position in the SIMD loop) and the
same gradients up to rounding, in every mode, with surface and vertex textures, alpha only, float64
and float32, one chunk and many. Double backward (create_graph=True) goes through the reference.
Inputs are built on the CPU and computed on ``tests.helpers.DEVICE`` (VMR_TEST_DEVICE=cuda checks CUDA)."""

from __future__ import annotations

import itertools

import pytest
import torch

import renderers
from renderers import binning
from renderers.backends.torch import function, pairs, raster
from tests.helpers import DEVICE, random_soup, random_textures

MODES = [
    dict(dist_mode=d, alpha_mode=a, rgb_mode=r, texture_type=t)
    for d, a, r, t in itertools.product(("euclidean", "barycentric", "hard"), ("prod", "sum", "hard"),
                                        ("softmax", "hard"), ("surface", "vertex"))  # fmt: skip
] + [dict(double_sided=True), dict(double_sided=True, rgb_mode="hard", texture_type="vertex"),
     dict(near=2.5, far=3.5), dict(background=(0.2, 0.5, 0.9))]  # fmt: skip
# (forward abs, gradient relative to its max); float32 gradients sum many terms in another order
TOL = {torch.float64: (1e-12, 1e-9), torch.float32: (2e-6, 2e-5)}
# Repeated gradients are bit-identical where the backend declares determinism (CPU), else to rounding.
REPEAT_TOL = 0.0 if DEVICE.type in renderers.get("torch").deterministic else 1e-12


def _on_device(fn):
    """fn(fv, tex, settings) on DEVICE, differentiable w.r.t. the CPU inputs, result on the CPU."""
    return lambda fv, tex, settings: fn(fv.to(DEVICE), None if tex is None else tex.to(DEVICE), settings).cpu()


HAND, REFERENCE = _on_device(function.rasterize), _on_device(raster.rasterize_autograd)


def _ids(m):
    return "-".join(str(v) for v in m.values()) or "default"


def _sphere(b=2, dtype=torch.float64, seed=0):
    """Two views of a level-2 icosphere (320 faces), randomly rotated, z in [2.3, 3.7]: occlusion,
    back faces and silhouettes, unlike a random soup."""
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.7)
    v = torch.tensor(m.vertices, dtype=torch.float64)
    q, _ = torch.linalg.qr(torch.randn(b, 3, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64))
    v = v @ q
    fv = v[:, torch.tensor(m.faces, dtype=torch.int64)]
    return torch.cat((fv[..., :2], 3.0 + fv[..., 2:]), -1).to(dtype)


def _run(fn, fv, tex, settings, upstream):
    """(output, dLoss/dfv, dLoss/dtex or None) of loss = sum(out * upstream) through ``fn``."""
    a = fv.detach().clone().requires_grad_(True)
    t = None if tex is None else tex.detach().clone().requires_grad_(True)
    out = fn(a, t, settings)
    (out * upstream).sum().backward()
    ga = torch.zeros_like(a) if a.grad is None else a.grad
    gt = None if t is None else (torch.zeros_like(t) if t.grad is None else t.grad)
    return out.detach(), ga, gt


def _compare(fv, tex, settings, seed=0):
    b, c = fv.shape[0], settings.out_channels
    g = torch.Generator().manual_seed(seed)
    upstream = torch.randn(b, c, settings.height, settings.width, generator=g, dtype=torch.float64).to(fv.dtype)
    ref = _run(REFERENCE, fv, tex, settings, upstream)
    got = _run(HAND, fv, tex, settings, upstream)
    fwd_tol, grad_tol = TOL[fv.dtype]
    torch.testing.assert_close(got[0], ref[0], rtol=0, atol=fwd_tol)
    for name, x, y in zip(("face_vertices", "textures"), got[1:], ref[1:]):
        if y is None:
            assert x is None
            continue
        scale = float(y.abs().max())
        err = float((x - y).abs().max())
        assert err <= grad_tol * max(scale, 1e-3), f"grad {name}: max error {err:.3g}, max {scale:.3g}"
    return ref


@pytest.mark.parametrize("mode", MODES, ids=_ids)
def test_hand_written_backward_equals_autograd_on_a_soup(mode):
    settings = renderers.RasterSettings(image_size=(15, 18), sigma=3e-3, gamma=3e-2, **mode)
    fv = random_soup(b=2, f=12, seed=3)
    _compare(fv, random_textures(fv, settings), settings)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex"), dict(dist_mode="barycentric", alpha_mode="sum"),
                                  dict(rgb_mode="hard", texture_type="vertex"), dict(gamma=1e-4, sigma=1e-5)],
                         ids=_ids)  # fmt: skip
def test_hand_written_backward_equals_autograd_on_a_sphere(mode, dtype):
    settings = renderers.RasterSettings(image_size=32, **{"sigma": 2e-4, "gamma": 1e-2, **mode})
    fv = _sphere(dtype=dtype)
    ref = _compare(fv, random_textures(fv, settings, r=3), settings)
    assert float(ref[1].abs().max()) > 0 and float(ref[2].abs().max()) > 0  # the scene has gradients


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("mode", [dict(), dict(alpha_mode="sum", dist_mode="barycentric"), dict(alpha_mode="hard"),
                                  dict(dist_mode="hard")], ids=_ids)  # fmt: skip
def test_alpha_only_equals_autograd(mode, dtype):
    settings = renderers.RasterSettings(image_size=32, sigma=2e-4, channels="alpha", **mode)
    _compare(_sphere(dtype=dtype), None, settings)


@pytest.mark.parametrize("mode", [dict(), dict(rgb_mode="hard", texture_type="vertex"), dict(channels="alpha")],
                         ids=_ids)  # fmt: skip
def test_many_chunks_equal_autograd(mode):
    """Several chunks: the pair sets are rebuilt in every pass, the backward included."""
    settings = renderers.RasterSettings(image_size=24, sigma=2e-4, gamma=1e-2, chunk_mb=2e-2, **mode)
    fv = _sphere(b=1)
    assert len(function.face_ranges(fv, settings)) > 5
    _compare(fv, None if settings.alpha_only else random_textures(fv, settings), settings)


def test_box_pairs_are_binnings_pairs():
    """The per-face / per-column box test gives binning.enumerate_pairs' pairs, in its order, and
    the pixel centres of binning.pixel_x / pixel_y."""
    scenes = [(_sphere(dtype=torch.float32), renderers.RasterSettings(image_size=(40, 56), sigma=1e-4))]
    scenes += [(random_soup(b=2, f=30, seed=s, dtype=dt), renderers.RasterSettings(image_size=(13, 21), sigma=1e-3))
               for s, dt in ((0, torch.float64), (1, torch.float32))]  # fmt: skip
    for fv, settings in scenes:
        n = fv.shape[0] * fv.shape[1]
        for rng in ((0, n), (5, n // 2)):
            want, got = binning.enumerate_pairs(fv, settings, rng), pairs.box_pairs(fv, settings, rng)
            assert want.pixel.numel() > 0
            assert torch.equal(got.bf, want.bf) and torch.equal(got.pixel, want.pixel)
            assert torch.equal(got.px, binning.pixel_x(want.col, settings, fv.dtype))
            assert torch.equal(got.py, binning.pixel_y(want.row, settings, fv.dtype))


def test_first_order_backward_does_not_use_autograd(monkeypatch):
    """The first-order gradient is the hand-written one: the reference path is never entered, and the
    output's graph node is the backend's own Function."""
    settings = renderers.RasterSettings(image_size=16, sigma=2e-3, gamma=3e-2)
    fv = random_soup(b=1, f=6, seed=4).requires_grad_(True)
    tex = random_textures(fv, settings).requires_grad_(True)

    def refuse(*_a, **_k):
        raise AssertionError("autograd reference path entered")

    monkeypatch.setattr(function, "rasterize_autograd", refuse)
    out = renderers.rasterize(fv.to(DEVICE), tex.to(DEVICE), settings, renderer="torch")
    assert type(out.grad_fn).__name__ == "_RasterizeBackward"
    out.square().sum().backward()
    assert float(fv.grad.abs().max()) > 0 and float(tex.grad.abs().max()) > 0
    with pytest.raises(AssertionError, match="reference path entered"):  # create_graph needs it: the patch is live
        torch.autograd.grad(HAND(fv, tex, settings).sum(), fv, create_graph=True)


@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex", rgb_mode="hard"), dict(channels="alpha")],
                         ids=_ids)  # fmt: skip
def test_double_backward_is_the_reference_and_first_order_matches(mode):
    """create_graph=True: the gradient equals the hand-written one and its own gradient (a
    Hessian-vector product) equals the autograd reference path's, which differentiates terms.py."""
    assert renderers.get("torch").supports_double_backward
    settings = renderers.RasterSettings(image_size=(7, 9), sigma=4e-3, gamma=3e-2, **mode)
    fv = random_soup(b=1, f=3, seed=11, span=0.8)
    tex = None if settings.alpha_only else random_textures(fv, settings, r=2)
    g = torch.Generator().manual_seed(12)
    upstream = torch.rand(1, settings.out_channels, 7, 9, generator=g, dtype=fv.dtype)
    direction = torch.randn(fv.shape, generator=g, dtype=fv.dtype)

    def hvp(fn):
        a = fv.clone().requires_grad_(True)
        t = None if tex is None else tex.clone().requires_grad_(True)
        (g_fv,) = torch.autograd.grad((fn(a, t, settings) * upstream).sum(), a, create_graph=True)
        (h,) = torch.autograd.grad((g_fv * direction).sum(), a)
        return g_fv.detach(), h

    g_hand, h_hand = hvp(HAND)
    g_ref, h_ref = hvp(REFERENCE)
    _, first, _ = _run(HAND, fv, tex, settings, upstream)
    torch.testing.assert_close(g_hand, g_ref, rtol=0, atol=REPEAT_TOL * float(g_ref.abs().max()))
    torch.testing.assert_close(first, g_ref, rtol=1e-9, atol=1e-9 * float(g_ref.abs().max()))
    torch.testing.assert_close(h_hand, h_ref, rtol=0, atol=REPEAT_TOL * float(h_ref.abs().max()))
    assert float(h_ref.abs().max()) > 1e-3  # a second-order term to check


def test_only_one_input_needs_a_gradient():
    settings = renderers.RasterSettings(image_size=16, sigma=2e-3, gamma=3e-2, texture_type="vertex")
    fv = random_soup(b=1, f=6, seed=5)
    tex = random_textures(fv, settings)
    upstream = torch.rand(1, 4, 16, 16, generator=torch.Generator().manual_seed(0), dtype=fv.dtype)
    _, g_fv, g_tex = _run(HAND, fv, tex, settings, upstream)
    a = fv.clone().requires_grad_(True)
    (HAND(a, tex, settings) * upstream).sum().backward()
    torch.testing.assert_close(a.grad, g_fv, rtol=0, atol=REPEAT_TOL * float(g_fv.abs().max()))
    t = tex.clone().requires_grad_(True)
    (HAND(fv, t, settings) * upstream).sum().backward()
    torch.testing.assert_close(t.grad, g_tex, rtol=0, atol=REPEAT_TOL * float(g_tex.abs().max()))


def test_retained_graph_gives_the_same_gradient_twice():
    settings = renderers.RasterSettings(image_size=16, sigma=2e-3, gamma=3e-2)
    fv = random_soup(b=1, f=6, seed=6).requires_grad_(True)
    tex = random_textures(fv, settings)
    loss = HAND(fv, tex, settings).square().sum()
    (first,) = torch.autograd.grad(loss, fv, retain_graph=True)
    (second,) = torch.autograd.grad(loss, fv)
    assert float(first.abs().max()) > 0
    torch.testing.assert_close(second, first, rtol=0, atol=REPEAT_TOL * float(first.abs().max()))


@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex"), dict(dist_mode="barycentric", alpha_mode="sum"),
                                  dict(rgb_mode="hard", texture_type="vertex"), dict(channels="alpha")],
                         ids=_ids)  # fmt: skip
def test_cuda_sums_path_matches(mode, monkeypatch):
    """The sums CUDA takes (``sums.add_rows_`` through the sorted ``index_put_``), run here on the
    same inputs: the forward and gradients of the default path, to rounding. (On CUDA the conformance
    suite's declared-determinism test checks that they repeat bit for bit.)"""
    from renderers.backends.torch import sums

    settings = renderers.RasterSettings(image_size=32, sigma=2e-4, gamma=1e-2, **mode)
    fv = _sphere()
    tex = None if settings.alpha_only else random_textures(fv, settings, r=3)
    g = torch.Generator().manual_seed(2)
    upstream = torch.randn(2, settings.out_channels, 32, 32, generator=g, dtype=torch.float64)
    plain = _run(HAND, fv, tex, settings, upstream)
    used = []
    monkeypatch.setattr(sums, "fixed_order_put", lambda device: used.append(device) or True)
    put = _run(HAND, fv, tex, settings, upstream)
    assert used  # the index_put_ branch ran
    torch.testing.assert_close(put[0], plain[0], rtol=0, atol=1e-12)
    for x, y in zip(put[1:], plain[1:]):
        if y is None:
            assert x is None
            continue
        assert float(y.abs().max()) > 0
        torch.testing.assert_close(x, y, rtol=0, atol=1e-10 * float(y.abs().max()))
