"""CPU gradients that must repeat bit for bit whatever the machine's load.

The torch and warp backends declare themselves deterministic on the CPU. Autograd's backward of
advanced indexing (``x[index]``) adds float32 rows with atomics across threads on the CPU
(``index_put_(accumulate=True)``), so every gather of a row that many pairs share (a face's
corners, a texel) goes through ``index_select``, whose backward adds in index order. These
scenes repeat rows far more often than the conformance suite's determinism scene, so an
order-dependent sum shows within a few calls.
"""

import pytest
import torch

import renderers
from tests.helpers import random_soup, random_textures


def _grads(backend, fv, tex, settings, upstream):
    a, t = fv.clone().requires_grad_(True), tex.clone().requires_grad_(True)
    out = renderers.rasterize(a, t, settings, renderer=backend)
    (out * upstream).sum().backward()
    return out.detach(), a.grad, t.grad


@pytest.mark.parametrize("texture_type", ["surface", "vertex"])
@pytest.mark.parametrize("backend", ["torch", "warp"])
def test_float32_gradients_repeat_bit_for_bit(backend, texture_type):
    if renderers.available()[backend] != "available":
        pytest.skip(f"backend {backend!r} {renderers.available()[backend]}")
    assert "cpu" in renderers.get(backend).deterministic
    settings = renderers.RasterSettings(image_size=48, sigma=1e-3, gamma=1e-2, texture_type=texture_type)
    fv = random_soup(b=2, f=80, dtype=torch.float32, seed=7, span=0.9)
    tex = random_textures(fv, settings, r=3)
    upstream = torch.rand(2, 4, 48, 48, generator=torch.Generator().manual_seed(8))
    first = _grads(backend, fv, tex, settings, upstream)
    for _ in range(4):
        again = _grads(backend, fv, tex, settings, upstream)
        for name, x, y in zip(("rgba", "grad face_vertices", "grad textures"), first, again):
            assert torch.equal(x, y), f"{backend}: {name} differs between identical calls"


def test_face_vertices_gradient_repeats_bit_for_bit():
    """Each vertex's gradient sums over the faces that use it: in index order, every time."""
    g = torch.Generator().manual_seed(0)
    verts = torch.rand(4, 2000, 3, generator=g)
    faces = torch.randint(0, 2000, (20000, 3), generator=g)
    upstream = torch.rand(4, 20000, 3, 3, generator=g)
    grads = []
    for _ in range(5):
        v = verts.clone().requires_grad_(True)
        (renderers.face_vertices(v, faces) * upstream).sum().backward()
        grads.append(v.grad)
    assert all(torch.equal(grads[0], x) for x in grads[1:])
