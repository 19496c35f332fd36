"""The alpha-only path (``RasterSettings(channels="alpha")``) on every backend: no textures, alpha
(B, 1, H, W) equal to the full path's alpha channel and gradients w.r.t. face_vertices equal to
those of that channel; bit for bit on a backend that declares itself deterministic on this device
(the same sums in the same order), to float rounding on one that sums with atomics (drjit).
"""

import pytest
import torch
import trimesh

import renderers
from tests.helpers import DEVICE, random_soup

SIZE = (18, 22)
# every mode of the coverage and alpha (steps 3-4), with RGB settings that the alpha must ignore
MODES = [
    dict(),
    dict(alpha_mode="sum"),
    dict(dist_mode="barycentric"),
    dict(dist_mode="barycentric", alpha_mode="sum"),
    dict(dist_mode="hard"),
    dict(dist_mode="hard", alpha_mode="sum"),
    dict(alpha_mode="hard"),
    dict(rgb_mode="hard", texture_type="vertex"),
    dict(double_sided=True, near=3.0, far=3.5),
]


def _soft(mode) -> bool:
    """Whether alpha has a gradient in this mode (soft coverage, soft alpha)."""
    return mode.get("dist_mode") != "hard" and mode.get("alpha_mode") != "hard"


SOFT_MODES = [m for m in MODES if _soft(m) and not {"rgb_mode", "double_sided"} & set(m)]


def _ids(m):
    return "-".join(f"{k}={v}" for k, v in m.items()) or "default"


def _sphere(dtype, b=2, seed=0):
    """A closed, lumpy icosphere (320 faces) as face_vertices (B, F, 3, 3): front and back faces,
    shared edges, silhouette slivers."""
    m = trimesh.creation.icosphere(subdivisions=2)
    g = torch.Generator().manual_seed(seed)
    v = torch.tensor(m.vertices, dtype=torch.float64)
    v = v + 0.05 * torch.randn(b, len(v), 3, generator=g, dtype=torch.float64)
    fv = v[:, torch.tensor(m.faces, dtype=torch.int64)]
    fv = torch.cat((0.7 * fv[..., :2], 3.0 + fv[..., 2:]), -1)
    return fv.to(dtype)


def _scenes(dtype):
    return {"sphere": _sphere(dtype), "soup": random_soup(b=2, f=12, seed=3, span=0.9).to(dtype)}


def _textures(fv, settings):
    t = 3 if settings.texture_type == "vertex" else 4
    g = torch.Generator().manual_seed(7)
    return torch.rand(*fv.shape[:2], t, 3, generator=g, dtype=fv.dtype)


def _deterministic(backend) -> bool:
    return DEVICE.type in renderers.get(backend).deterministic


def _full_and_alpha(backend, fv, settings, upstream):
    """(full rgba's alpha (B, H, W), its fv gradient, alpha-only (B, 1, H, W), its fv gradient), on
    DEVICE, results on the CPU; the same upstream gradient (B, H, W) for both."""
    x = fv.to(DEVICE).requires_grad_(True)
    rgba = renderers.rasterize(x, _textures(fv, settings).to(DEVICE), settings, renderer=backend)
    (g_full,) = torch.autograd.grad((rgba[:, 3] * upstream.to(DEVICE)).sum(), x)
    y = fv.to(DEVICE).requires_grad_(True)
    alpha = renderers.rasterize(y, None, settings.replace(channels="alpha"), renderer=backend)
    (g_alpha,) = torch.autograd.grad((alpha[:, 0] * upstream.to(DEVICE)).sum(), y)
    return rgba[:, 3].detach().cpu(), g_full.cpu(), alpha.detach().cpu(), g_alpha.cpu()


@pytest.mark.parametrize("scene", ["sphere", "soup"])
@pytest.mark.parametrize("mode", MODES, ids=_ids)
def test_alpha_only_equals_the_full_alpha_channel(backend, dtype, mode, scene):
    settings = renderers.RasterSettings(image_size=SIZE, sigma=2e-3, gamma=1e-2, **mode)
    fv = _scenes(dtype)[scene]
    upstream = torch.randn(fv.shape[0], *SIZE, generator=torch.Generator().manual_seed(1), dtype=dtype)
    a_full, g_full, alpha, g_alpha = _full_and_alpha(backend, fv, settings, upstream)
    assert alpha.shape == (fv.shape[0], 1, *SIZE) and alpha.dtype == dtype
    assert 0.02 < float((alpha > 0).double().mean()) < 0.98  # the scene covers part of the image
    assert _soft(mode) == bool(g_full.abs().sum() > 0)  # a gradient exactly where alpha has one
    _assert_same(backend, a_full, g_full, alpha, g_alpha)


def _assert_same(backend, a_full, g_full, alpha, g_alpha):
    if _deterministic(backend):  # the same sums in the same order: bit for bit
        assert torch.equal(alpha[:, 0], a_full)
        assert torch.equal(g_alpha, g_full)
    else:  # atomics reorder the per-pixel and per-face sums
        eps = torch.finfo(alpha.dtype).eps
        torch.testing.assert_close(alpha[:, 0], a_full, rtol=0, atol=8 * eps)
        torch.testing.assert_close(g_alpha, g_full, rtol=0, atol=1e3 * eps * float(g_full.abs().max()) + 1e-30)


def test_alpha_only_many_chunks_torch():
    """The torch backend's chunked accumulation (checkpointed chunks) gives the alpha-only path the
    same results as the full path, and as one chunk to rounding."""
    chunked = renderers.RasterSettings(image_size=SIZE, sigma=2e-3, chunk_mb=0.02)
    one = chunked.replace(chunk_mb=512.0)
    fv = _sphere(torch.float64)
    upstream = torch.randn(2, *SIZE, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    results = {}
    for s in (chunked, one):
        results[s.chunk_mb] = _full_and_alpha("torch", fv, s, upstream)
        _assert_same("torch", *results[s.chunk_mb])
    torch.testing.assert_close(results[0.02][2], results[512.0][2], rtol=0, atol=1e-15)
    torch.testing.assert_close(results[0.02][3], results[512.0][3], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("mode", SOFT_MODES, ids=_ids)
def test_gradcheck_alpha_only_float64(backend, mode):
    settings = renderers.RasterSettings(image_size=(7, 9), sigma=4e-3, channels="alpha", **mode)
    fv = random_soup(b=1, f=3, seed=11, span=0.8).requires_grad_(True)
    nondet = 0.0 if _deterministic(backend) else 1e-12

    def f(x):
        return renderers.rasterize(x.to(DEVICE), None, settings, renderer=backend).cpu()

    assert torch.autograd.gradcheck(f, (fv,), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True, nondet_tol=nondet)
    small = renderers.RasterSettings(image_size=(5, 6), sigma=5e-3, channels="alpha", **mode)
    fv2 = random_soup(b=1, f=2, seed=5, span=0.7).requires_grad_(True)

    def f2(x):
        return renderers.rasterize(x.to(DEVICE), None, small, renderer=backend).cpu()

    assert torch.autograd.gradcheck(f2, (fv2,), eps=1e-6, atol=1e-6, rtol=1e-4, nondet_tol=nondet)


@pytest.mark.parametrize("mode", [dict(dist_mode="hard"), dict(alpha_mode="hard")], ids=_ids)
def test_hard_alpha_is_in_the_graph_with_a_zero_gradient(backend, mode):
    """As the full path's alpha channel: the output takes part in autograd (loss.backward() works),
    its gradient is 0."""
    settings = renderers.RasterSettings(image_size=SIZE, sigma=2e-3, channels="alpha", **mode)
    x = _sphere(torch.float64).to(DEVICE).requires_grad_(True)
    alpha = renderers.rasterize(x, None, settings, renderer=backend)
    assert alpha.requires_grad
    alpha.sum().backward()
    assert x.grad is not None and not bool(x.grad.abs().sum())


def test_textures_are_required_for_rgba_and_refused_for_alpha(backend):
    fv = random_soup(b=1, f=3, seed=1).to(DEVICE)
    rgba = renderers.RasterSettings(image_size=8)
    with pytest.raises(ValueError, match=r"textures: required with RasterSettings.channels='rgba'"):
        renderers.rasterize(fv, None, rgba, renderer=backend)
    with pytest.raises(ValueError, match=r"textures: RasterSettings.channels='alpha' .* pass textures=None"):
        renderers.rasterize(fv, torch.zeros(1, 3, 9, 3, dtype=fv.dtype, device=DEVICE), rgba, renderer=backend,
                            channels="alpha")  # fmt: skip
    with pytest.raises(TypeError, match="face_vertices"):
        renderers.rasterize(fv.long(), None, rgba.replace(channels="alpha"), renderer=backend)


def test_channels_setting_is_validated():
    with pytest.raises(ValueError, match=r"RasterSettings.channels='rgb': expected one of 'rgba', 'alpha'"):
        renderers.RasterSettings(channels="rgb")
    s = renderers.RasterSettings(channels="alpha")
    assert s.alpha_only and s.out_channels == 1
    assert not s.replace(channels="rgba").alpha_only and s.replace(channels="rgba").out_channels == 4


def test_zbuffer_ignores_channels(backend):
    fv = _sphere(torch.float64).to(DEVICE)
    settings = renderers.RasterSettings(image_size=SIZE)
    want = renderers.zbuffer(fv, settings, renderer=backend)
    got = renderers.zbuffer(fv, settings.replace(channels="alpha"), renderer=backend)
    assert (want[1] >= 0).any()
    assert torch.equal(want[0], got[0]) and torch.equal(want[1], got[1])


def test_torch_alpha_only_does_no_rgb_work(monkeypatch):
    """The torch backend's alpha-only path reaches none of the RGB terms (depth, colour gather,
    softmax depth): each raises here, and the alpha still comes out."""
    from renderers.backends.torch import terms

    def refuse(*_a, **_k):
        raise AssertionError("RGB work in the alpha-only path")

    for name in ("gather_colour", "normalized_depth", "vertex_colour", "texel_index"):
        monkeypatch.setattr(terms, name, refuse)
    fv = _sphere(torch.float64).requires_grad_(True)
    for mode in MODES:
        settings = renderers.RasterSettings(image_size=SIZE, sigma=2e-3, channels="alpha", **mode)
        alpha = renderers.rasterize(fv, None, settings, renderer="torch")
        alpha.sum().backward()
        assert float((alpha > 0).double().mean()) > 0.02
    with pytest.raises(AssertionError, match="RGB work"):  # the patch is live: the full path hits it
        renderers.rasterize(fv, _textures(fv, settings), settings.replace(channels="rgba"), renderer="torch")
