"""Gradients against central finite differences in float64, in every mode that has a gradient."""

import itertools

import pytest
import torch

import renderers
from tests.helpers import random_soup, random_textures, rasterize

GRAD_MODES = [
    dict(dist_mode=d, alpha_mode=a, rgb_mode=r, texture_type=t)
    for d, a, r, t in itertools.product(
        ("euclidean", "barycentric", "hard"), ("prod", "sum"), ("softmax", "hard"), ("surface", "vertex")
    )
] + [dict(double_sided=True), dict(double_sided=True, texture_type="vertex", rgb_mode="hard")]


def _ids(m):
    return "-".join(str(v) for v in m.values())


def _function(backend, settings, upstream_seed=3):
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
        _function(backend, settings), (fv, tex), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True
    )


@pytest.mark.parametrize("mode", [dict(), dict(texture_type="vertex"), dict(alpha_mode="sum", dist_mode="barycentric")],
                         ids=_ids)  # fmt: skip
def test_gradcheck_full_jacobian(backend, mode):
    """The full Jacobian, entry by entry, on one small scene per main mode."""
    settings = renderers.RasterSettings(image_size=(5, 6), sigma=5e-3, gamma=5e-2, **mode)
    fv = random_soup(b=1, f=2, seed=5, span=0.7).requires_grad_(True)
    tex = random_textures(fv, settings, r=2).requires_grad_(True)
    assert torch.autograd.gradcheck(_function(backend, settings), (fv, tex), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gradients_are_not_trivially_zero(backend):
    settings = renderers.RasterSettings(image_size=8, sigma=4e-3, gamma=3e-2)
    fv = random_soup(b=1, f=3, seed=11).requires_grad_(True)
    tex = random_textures(fv, settings).requires_grad_(True)
    rasterize(fv, tex, settings, renderer=backend).square().sum().backward()
    assert fv.grad.abs().sum() > 1e-3 and tex.grad.abs().sum() > 1e-3
    assert fv.grad[..., 2].abs().sum() > 0  # depth gradients through the softmax
