"""Gradients against central finite differences in float64, in every mode that has a gradient."""

import itertools

import pytest
import torch

import renderers
from tests.helpers import DEVICE, random_soup, random_textures, rasterize

GRAD_MODES = [
    dict(dist_mode=d, alpha_mode=a, rgb_mode=r, texture_type=t)
    for d, a, r, t in itertools.product(
        ("euclidean", "barycentric", "hard"), ("prod", "sum"), ("softmax", "hard"), ("surface", "vertex")
    )
] + [dict(double_sided=True), dict(double_sided=True, texture_type="vertex", rgb_mode="hard")]


def _ids(m):
    return "-".join(str(v) for v in m.values())


def _nondet_tol(backend, settings) -> float:
    """gradcheck runs the backward twice and compares: exactly for a backend that declares its
    backward reentrant on this device in these modes (``Backend.reentrant``: deterministic, or
    summing its gradients in a fixed order), to rounding level (1e-12 absolute, float64) for one
    that sums with atomics there."""
    return 0.0 if DEVICE.type in renderers.get(backend).reentrant(settings) else 1e-12


def _function(backend, settings):
    def f(fv, tex):
        return rasterize(fv, tex, settings, renderer=backend)

    return f


@pytest.mark.parametrize("mode", GRAD_MODES, ids=_ids)
def test_gradcheck_float64(backend, mode):
    settings = renderers.RasterSettings(image_size=(7, 9), sigma=4e-3, gamma=3e-2, **mode)
    fv = random_soup(b=1, f=3, seed=11, span=0.8).requires_grad_(True)
    tex = random_textures(fv, settings, r=2).requires_grad_(True)
    # fast_mode compares v^T J u along random directions with central differences of the forward
    assert torch.autograd.gradcheck(
        _function(backend, settings), (fv, tex), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True,
        nondet_tol=_nondet_tol(backend, settings),
    )


@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex"), dict(alpha_mode="sum", dist_mode="barycentric")],
                         ids=_ids)  # fmt: skip
def test_gradcheck_full_jacobian(backend, mode):
    """The full Jacobian, entry by entry, on one small scene per main mode."""
    settings = renderers.RasterSettings(image_size=(5, 6), sigma=5e-3, gamma=5e-2, **mode)
    fv = random_soup(b=1, f=2, seed=5, span=0.7).requires_grad_(True)
    tex = random_textures(fv, settings, r=2).requires_grad_(True)
    assert torch.autograd.gradcheck(_function(backend, settings), (fv, tex), eps=1e-6, atol=1e-6, rtol=1e-4,
                                    nondet_tol=_nondet_tol(backend, settings))


def test_gradients_are_not_trivially_zero(backend):
    settings = renderers.RasterSettings(image_size=8, sigma=4e-3, gamma=3e-2)
    fv = random_soup(b=1, f=3, seed=11).requires_grad_(True)
    tex = random_textures(fv, settings).requires_grad_(True)
    rasterize(fv, tex, settings, renderer=backend).square().sum().backward()
    assert fv.grad.abs().sum() > 1e-3 and tex.grad.abs().sum() > 1e-3
    assert fv.grad[..., 2].abs().sum() > 0  # depth gradients through the softmax


def test_declared_determinism(backend):
    """A backend that declares itself deterministic on this device repeats outputs and gradients
    bit for bit on a scene big enough to spread over many threads (many faces per pixel and
    pixels per face); the others repeat them to rounding level."""
    settings = renderers.RasterSettings(image_size=48, sigma=1e-3, gamma=1e-2)
    fv = random_soup(b=2, f=60, dtype=torch.float32, seed=2, span=0.9)
    tex = random_textures(fv, settings, r=2)
    upstream = torch.rand(2, 4, 48, 48, generator=torch.Generator().manual_seed(4))
    runs = []
    for _ in range(3):
        a, t = fv.clone().requires_grad_(True), tex.clone().requires_grad_(True)
        out = rasterize(a, t, settings, renderer=backend)
        (out * upstream).sum().backward()
        runs.append((out.detach(), a.grad, t.grad))
    exact = DEVICE.type in renderers.get(backend).deterministic
    for other in runs[1:]:
        for x, y in zip(runs[0], other):
            if exact:
                assert torch.equal(x, y)
            else:  # atomics reorder float32 sums: rounding of the largest terms, not of each value
                scale = float(x.abs().max())
                torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5 * scale)
