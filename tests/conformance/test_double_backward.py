"""Double backward (``create_graph=True``): exact where a backend declares it, a clear error otherwise.

Every backend declares ``supports_double_backward`` (``renderers.registry.Renderer``). One that
declares it must give Hessian-vector products equal to central differences of its own gradient
(and to the torch backend's double backward); one that does not must raise a ``RuntimeError``
naming itself as soon as a differentiable gradient is asked for, never a gradient that silently
lacks the second-order terms (as in a gradient penalty ``loss + |grad|^2``).
"""

import pytest
import torch

import renderers
from tests.helpers import random_soup, random_textures, rasterize

MODES = [
    dict(),
    dict(texture_type="vertex"),
    dict(dist_mode="barycentric", alpha_mode="sum"),
    dict(rgb_mode="hard", texture_type="vertex", double_sided=True),
    dict(chunk_mb=1e-4),  # the torch backend in several checkpointed chunks
]


def _ids(m):
    return "-".join(str(v) for v in m.values()) or "default"


def _scene(mode, seed=11):
    settings = renderers.RasterSettings(image_size=(7, 9), sigma=4e-3, gamma=3e-2, **mode)
    fv = random_soup(b=1, f=3, seed=seed, span=0.8)
    tex = random_textures(fv, settings, r=2)
    g = torch.Generator().manual_seed(seed + 1)
    upstream = torch.rand(1, 4, 7, 9, generator=g, dtype=fv.dtype)
    directions = (torch.randn(fv.shape, generator=g, dtype=fv.dtype), torch.randn(tex.shape, generator=g, dtype=fv.dtype))
    return settings, fv, tex, upstream, directions


def _gradient(backend, settings, fv, tex, upstream, create_graph):
    """(d loss / d fv, d loss / d tex) of loss = sum(rgba * upstream), zeros where unused."""
    fv = fv if fv.requires_grad else fv.detach().clone().requires_grad_(True)
    tex = tex if tex.requires_grad else tex.detach().clone().requires_grad_(True)
    out = rasterize(fv, tex, settings, renderer=backend)
    grads = torch.autograd.grad((out * upstream).sum(), (fv, tex), create_graph=create_graph, allow_unused=True)
    return tuple(torch.zeros_like(x) if g is None else g for g, x in zip(grads, (fv, tex)))


def _hvp(backend, settings, fv, tex, upstream, directions):
    """The Hessian of the loss times ``directions``, through double backward."""
    fv = fv.detach().clone().requires_grad_(True)
    tex = tex.detach().clone().requires_grad_(True)
    g_fv, g_tex = _gradient(backend, settings, fv, tex, upstream, create_graph=True)
    along = (g_fv * directions[0]).sum() + (g_tex * directions[1]).sum()
    h = torch.autograd.grad(along, (fv, tex), allow_unused=True)
    return tuple(torch.zeros_like(x) if g is None else g for g, x in zip(h, (fv, tex)))


def _hvp_by_differences(backend, settings, fv, tex, upstream, directions, eps=1e-6):
    """The same product from central differences of the backend's first-order gradient."""
    plus = _gradient(backend, settings, fv + eps * directions[0], tex + eps * directions[1], upstream, False)
    minus = _gradient(backend, settings, fv - eps * directions[0], tex - eps * directions[1], upstream, False)
    return tuple((p - m) / (2 * eps) for p, m in zip(plus, minus))


def test_every_backend_declares_it(backend):
    assert isinstance(renderers.get(backend).supports_double_backward, bool)


@pytest.mark.parametrize("mode", MODES, ids=_ids)
def test_double_backward_is_exact_or_refused(backend, mode):
    settings, fv, tex, upstream, directions = _scene(mode)
    if not renderers.get(backend).supports_double_backward:
        with pytest.raises(RuntimeError, match=rf"{backend!r} does not support double backward"):
            _hvp(backend, settings, fv, tex, upstream, directions)
        return
    got = _hvp(backend, settings, fv, tex, upstream, directions)
    want = _hvp_by_differences(backend, settings, fv, tex, upstream, directions)
    assert any(float(w.abs().max()) > 1e-3 for w in want), "the scene has no second-order term to check"
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-5 * float(w.abs().max()) + 1e-9)
    if backend != "torch":
        for g, w in zip(got, _hvp("torch", settings, fv, tex, upstream, directions)):
            torch.testing.assert_close(g, w, rtol=1e-7, atol=1e-9 * float(w.abs().max()) + 1e-12)


def test_gradient_penalty_never_loses_its_second_order_term(backend):
    """loss + |grad|^2 through one backward: the penalty's gradient is either there or refused."""
    settings, fv, tex, upstream, _ = _scene(dict())
    fv = fv.clone().requires_grad_(True)
    tex = tex.clone().requires_grad_(True)

    def penalised():
        out = rasterize(fv, tex, settings, renderer=backend)
        loss = (out * upstream).sum()
        (g_fv,) = torch.autograd.grad(loss, (fv,), create_graph=True)
        return loss + g_fv.square().sum()

    if not renderers.get(backend).supports_double_backward:
        with pytest.raises(RuntimeError, match=rf"{backend!r} does not support double backward"):
            penalised()
        return
    penalised().backward()
    with_penalty = fv.grad.clone()
    fv.grad = None
    out = rasterize(fv, tex, settings, renderer=backend)
    (out * upstream).sum().backward()
    assert float((with_penalty - fv.grad).abs().max()) > 1e-6  # the penalty's own gradient is there
