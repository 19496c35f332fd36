"""The Warp backend against the torch backend and a small dense evaluation of ``terms.py``.

Forward and gradients (random upstream gradient) for every mode combination, float64 tight and
float32 tolerant; a float64 finite-difference gradcheck; a tile holding hundreds of faces;
bit-identical gradients run to run and across CPU thread counts; the z-buffer.
"""

from __future__ import annotations

import itertools
import subprocess
import sys

import pytest
import torch

import renderers
from renderers import RasterSettings, binning
from renderers.backends.torch import terms

warp_status = renderers.available().get("warp", "not registered")
pytestmark = pytest.mark.skipif(warp_status != "available", reason=f"warp backend {warp_status}")

MODES = list(
    itertools.product(
        ("euclidean", "barycentric", "hard"),  # dist_mode
        ("prod", "sum", "hard"),  # alpha_mode
        ("softmax", "hard"),  # rgb_mode
        ("surface", "vertex"),  # texture_type
        (False, True),  # double_sided
    )
)


def _mode_id(m):
    return "-".join(str(v) if not isinstance(v, bool) else ("ds" if v else "ss") for v in m)


def scene(b=2, f=7, r=3, texture_type="surface", dtype=torch.float64, seed=0, spread=0.8):
    """Random faces of mixed winding and size over the image (depths 0.6..4, so some pixels are nearer
    than ``near``), one face behind the camera, one shrunk to a point, one sliver."""
    g = torch.Generator().manual_seed(seed)
    centre = (torch.rand(b, f, 1, 2, generator=g, dtype=torch.float64) * 2 - 1) * spread
    size = 0.15 + 0.5 * torch.rand(b, f, 1, 1, generator=g, dtype=torch.float64)
    xy = centre + size * (torch.rand(b, f, 3, 2, generator=g, dtype=torch.float64) * 2 - 1)
    z = 0.6 + 3.4 * torch.rand(b, f, 3, 1, generator=g, dtype=torch.float64)
    fv = torch.cat([xy, z], dim=-1)
    fv[0, 0, 1, 2] = -0.5  # a corner behind the camera: the face is skipped everywhere
    if b > 1 and f > 2:
        fv[1, 1, 1:] = fv[1, 1, 0]  # a face shrunk to a point (zero area, zero-length edges)
        fv[1, 2, 2, :2] = 0.5 * (fv[1, 2, 0, :2] + fv[1, 2, 1, :2]) + 1e-3  # a sliver
    t = r * r if texture_type == "surface" else 3
    tex = torch.rand(b, f, t, 3, generator=g, dtype=torch.float64)
    return fv.to(dtype), tex.to(dtype)


def dense_reference(fv: torch.Tensor, tex: torch.Tensor, s: RasterSettings) -> torch.Tensor:
    """Every pixel against every face with ``terms.py`` and autograd: (B, 4, H, W)."""
    b, f = fv.shape[:2]
    h, w = s.height, s.width
    rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    px = binning.pixel_x(cols.reshape(-1), s, fv.dtype).view(1, -1, 1)
    py = binning.pixel_y(rows.reshape(-1), s, fv.dtype).view(1, -1, 1)
    t = terms.pair_terms(fv.unsqueeze(1), px, py, s)  # (B, P, F)
    x, y = fv[..., 0].unsqueeze(1), fv[..., 1].unsqueeze(1)
    g = s.sqrt_threshold
    box = (px >= x.amin(-1) - g) & (px <= x.amax(-1) + g) & (py >= y.amin(-1) - g) & (py <= y.amax(-1) + g)
    t.keep = t.keep & box & (fv[..., 2] > 0).all(-1).unsqueeze(1)
    t.rgb_ok = t.rgb_ok & t.keep
    d = terms.coverage(t, s)
    if s.alpha_mode == "prod":
        if s.dist_mode == "hard":
            alpha = t.keep.any(-1).to(fv.dtype)
        else:
            alpha = -torch.expm1(-terms.neg_log_transmittance(t).sum(-1))
    elif s.alpha_mode == "sum":
        alpha = d.sum(-1) / f
    else:
        alpha = (t.keep & (d > 0.5)).any(-1).to(fv.dtype)
    tex_bp = tex.unsqueeze(1).expand(b, h * w, *tex.shape[1:])  # (B, P, F, T, 3)
    if s.texture_type == "vertex":
        colour = terms.vertex_colour(t.wn, tex_bp)  # (B, P, F, 3)
    else:
        idx = terms.texel_index(t.wn, round(tex.shape[2] ** 0.5))
        colour = tex_bp.gather(-2, idx[..., None, None].expand(*idx.shape, 1, 3)).squeeze(-2)
    bg = torch.tensor(s.background, dtype=fv.dtype)
    if s.rgb_mode == "softmax":
        zt = terms.normalized_depth(t, s)
        shift = torch.where(t.rgb_ok, zt, torch.full_like(zt, -1.0)).amax(-1).clamp(min=s.bg_eps).detach()
        arg = torch.where(t.rgb_ok, (zt - shift.unsqueeze(-1)) / s.gamma, torch.full_like(zt, -torch.inf))
        wgt = d * torch.exp(arg)
        e_bg = torch.exp((s.bg_eps - shift) / s.gamma).unsqueeze(-1)
        rgb = ((wgt.unsqueeze(-1) * colour).sum(-2) + e_bg * bg) / (wgt.sum(-1, keepdim=True) + e_bg)
    else:
        cand = t.rgb_ok & t.inside01
        z = torch.where(cand, t.zp, torch.full_like(t.zp, torch.inf))
        first = (cand & (z == z.amin(-1, keepdim=True))).int().argmax(-1)
        win = cand.gather(-1, first.unsqueeze(-1))
        c = colour.gather(-2, first[..., None, None].expand(b, h * w, 1, 3)).squeeze(-2)
        rgb = torch.where(win, c, bg)
    return torch.cat([rgb, alpha.unsqueeze(-1)], -1).reshape(b, h, w, 4).permute(0, 3, 1, 2)


def render_and_grads(fv, tex, s, renderer, upstream, reference=False):
    fv = fv.detach().clone().requires_grad_(True)
    tex = tex.detach().clone().requires_grad_(True)
    out = dense_reference(fv, tex, s) if reference else renderers.rasterize(fv, tex, s, renderer=renderer)
    gfv, gtex = torch.autograd.grad((out * upstream).sum(), (fv, tex), allow_unused=True)
    gfv = torch.zeros_like(fv) if gfv is None else gfv
    gtex = torch.zeros_like(tex) if gtex is None else gtex
    return out.detach(), gfv, gtex


def settings_for(mode, **kw):
    dist, alpha, rgb, tex_type, ds = mode
    base = dict(image_size=(12, 16), sigma=2e-3, gamma=3e-2, dist_mode=dist, alpha_mode=alpha, rgb_mode=rgb,
                texture_type=tex_type, double_sided=ds, background=(0.2, 0.4, 0.6))  # fmt: skip
    base.update(kw)
    return RasterSettings(**base)


def _close(a, b, atol, rtol, what):
    """max |a - b| <= atol + rtol max |b|; both finite."""
    for x, who in ((a, "got"), (b, "reference")):
        assert bool(torch.isfinite(x).all()), f"{what}: {int((~torch.isfinite(x)).sum())} {who} values not finite"
    scale = b.abs().max().item() if b.numel() else 0.0
    err = (a - b).abs().max().item() if b.numel() else 0.0
    assert err <= atol + rtol * scale, f"{what}: max |diff| {err:.3e} (scale {scale:.3e})"


@pytest.mark.parametrize("mode", MODES, ids=_mode_id)
def test_float64_matches_torch_and_dense(mode):
    s = settings_for(mode, image_size=(12, 16) if mode[4] else (16, 12))
    fv, tex = scene(texture_type=mode[3], seed=MODES.index(mode))
    up = torch.randn(2, 4, s.height, s.width, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    got = render_and_grads(fv, tex, s, "warp", up)
    for name, ref in (("torch", render_and_grads(fv, tex, s, "torch", up)),
                      ("dense", render_and_grads(fv, tex, s, None, up, reference=True))):  # fmt: skip
        _close(got[0], ref[0], 1e-10, 1e-10, f"rgba vs {name}")
        _close(got[1], ref[1], 1e-10, 1e-9, f"d/d face_vertices vs {name}")
        _close(got[2], ref[2], 1e-10, 1e-9, f"d/d textures vs {name}")


def _rel(a, b, floor=1e-2):
    """Relative error of a w.r.t. b in norm, with an absolute floor per element: where b is tiny
    (e.g. softmax gradients of a lone face against a background of weight exp(-98)) both are rounding
    noise of c_f - I, of about one float32 ulp in a."""
    assert bool(torch.isfinite(a).all()) and bool(torch.isfinite(b).all())
    return ((a.double() - b).norm() / (b.norm() + floor * b.numel() ** 0.5)).item()


@pytest.mark.parametrize("mode", MODES, ids=_mode_id)
def test_float32_matches_float64(mode):
    s = settings_for(mode, gamma=1e-2, image_size=(16, 16))
    fv, tex = scene(texture_type=mode[3], seed=3, f=9)
    up = torch.randn(2, 4, 16, 16, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    ref = render_and_grads(fv, tex, s, "torch", up)
    got = render_and_grads(fv.float(), tex.float(), s, "warp", up.float())
    assert got[0].dtype == torch.float32 and got[1].dtype == torch.float32
    # a texel choice or an inside test may flip on a few pixels in float32
    diff = (got[0].double() - ref[0]).abs()
    assert (diff > 1e-5).double().mean() <= 0.01, f"{int((diff > 1e-5).sum())} values off by more than 1e-5"
    assert _rel(got[1], ref[1]) < 1e-3 and _rel(got[2], ref[2]) < 1e-3, (_rel(got[1], ref[1]), _rel(got[2], ref[2]))


@pytest.mark.parametrize("mode", [m for m in MODES if m[2] == "softmax" and m[1] != "hard" and not m[4]], ids=_mode_id)
def test_float32_small_gamma_forward(mode):
    """At gamma = 1e-4 the softmax multiplies depth rounding by 1e4 (spec, "Precision")."""
    s = settings_for(mode, gamma=1e-4, image_size=(16, 16))
    fv, tex = scene(texture_type=mode[3], seed=4, f=9)
    ref = renderers.rasterize(fv, tex, s, renderer="torch")
    got = renderers.rasterize(fv.float(), tex.float(), s, renderer="warp")
    diff = (got.double() - ref).abs()
    assert (diff > 2e-3).double().mean() <= 0.02, f"{int((diff > 2e-3).sum())} values off by more than 2e-3"


@pytest.mark.parametrize(
    "mode",
    [
        ("euclidean", "prod", "softmax", "vertex", False),
        ("barycentric", "sum", "softmax", "vertex", True),
        ("euclidean", "sum", "softmax", "surface", True),
        ("euclidean", "prod", "hard", "vertex", True),
        ("hard", "prod", "softmax", "vertex", True),
    ],
    ids=_mode_id,
)
def test_gradcheck_float64(mode):
    s = settings_for(mode, image_size=8, sigma=1e-2, gamma=1e-2)
    g = torch.Generator().manual_seed(5)
    fv = torch.tensor(
        [[[-0.55, -0.5, 2.0], [0.45, -0.4, 2.5], [-0.1, 0.6, 3.0]],
         [[0.05, -0.1, 2.2], [0.7, 0.2, 1.8], [0.2, 0.8, 2.6]],
         [[-0.7, 0.3, 2.8], [-0.2, 0.25, 2.4], [-0.5, 0.8, 2.0]]], dtype=torch.float64,
    ).unsqueeze(0)  # fmt: skip
    fv = fv + 0.01 * torch.rand(fv.shape, generator=g, dtype=torch.float64)
    t = 1 if mode[3] == "surface" else 3  # R = 1: the texel choice has no jumps
    tex = torch.rand(1, 3, t, 3, generator=g, dtype=torch.float64)
    fv.requires_grad_(True)
    tex.requires_grad_(True)
    fn = lambda a, b: renderers.rasterize(a, b, s, renderer="warp")  # noqa: E731
    assert torch.autograd.gradcheck(fn, (fv, tex), eps=1e-7, atol=1e-6, rtol=1e-4)


def test_crowded_tile_is_exact():
    """600 faces piled into one 8x8 tile: nothing overflows, the result is exact."""
    g = torch.Generator().manual_seed(7)
    n = 600
    centre = torch.tensor([-0.9, 0.9], dtype=torch.float64) + 0.1 * torch.rand(
        1, n, 1, 2, generator=g, dtype=torch.float64
    )
    xy = centre + 0.05 * (torch.rand(1, n, 3, 2, generator=g, dtype=torch.float64) * 2 - 1)
    z = 1.5 + torch.rand(1, n, 3, 1, generator=g, dtype=torch.float64)
    fv = torch.cat([xy, z], -1)
    tex = torch.rand(1, n, 4, 3, generator=g, dtype=torch.float64)
    s = RasterSettings(image_size=32, sigma=1e-4, gamma=1e-2, double_sided=True)
    assert binning.tile_bins(fv, s).max_per_tile >= 500
    up = torch.randn(1, 4, 32, 32, dtype=torch.float64, generator=g)
    got = render_and_grads(fv, tex, s, "warp", up)
    ref = render_and_grads(fv, tex, s, "torch", up)
    for a, b, what in zip(got, ref, ("rgba", "d/d face_vertices", "d/d textures")):
        _close(a, b, 1e-10, 1e-9, what)


def test_deterministic_across_runs_and_threads(monkeypatch):
    from renderers.backends.warp import backend

    monkeypatch.setattr(backend, "_MIN_SPLIT_WORK", 0)  # split even this small call
    s = RasterSettings(image_size=(40, 48), sigma=1e-3, gamma=1e-3, double_sided=True)
    fv, tex = scene(b=3, f=40, r=4, dtype=torch.float32, seed=11)
    up = torch.randn(3, 4, 40, 48, generator=torch.Generator().manual_seed(3))
    runs = []
    for n in ("2", "2", "1", "3"):
        monkeypatch.setenv("VMR_WARP_THREADS", n)
        runs.append(render_and_grads(fv, tex, s, "warp", up))
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            assert torch.equal(a, b)


@pytest.mark.parametrize("double_sided", [False, True])
def test_zbuffer_matches_torch(double_sided):
    s = RasterSettings(image_size=(20, 24), double_sided=double_sided)
    fv, _ = scene(b=2, f=12, seed=13)
    depth_w, index_w = renderers.zbuffer(fv, s, renderer="warp")
    depth_t, index_t = renderers.zbuffer(fv, s, renderer="torch")
    assert index_w.dtype == torch.int64 and depth_w.dtype == torch.float64
    assert torch.equal(index_w, index_t)
    _close(depth_w, depth_t, 1e-12, 1e-12, "depth")
    assert bool((index_w >= 0).any()) and bool((depth_w[index_w < 0] == -1).all())


def test_float32_large_sphere_close_to_torch():
    trimesh = pytest.importorskip("trimesh")
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.7)
    v = torch.tensor(sphere.vertices, dtype=torch.float32)
    f = torch.tensor(sphere.faces, dtype=torch.long)
    fv = v[f].unsqueeze(0).clone()
    fv[..., 2] = fv[..., 2] + 3.0
    tex = torch.rand(1, f.shape[0], 36, 3, generator=torch.Generator().manual_seed(0))
    s = RasterSettings(image_size=48, sigma=1e-4, gamma=1e-4)
    out_w = renderers.rasterize(fv, tex, s, renderer="warp")
    out_t = renderers.rasterize(fv, tex, s, renderer="torch")
    diff = (out_w - out_t).abs()
    assert (diff > 1e-3).float().mean() <= 0.02 and float(diff[:, 3].max()) < 1e-4


def test_import_renderers_does_not_import_warp():
    code = "import sys, renderers; assert 'warp' not in sys.modules, 'warp imported eagerly'"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    s = settings_for(("euclidean", "prod", "softmax", "surface", False))
    fv, tex = scene()
    up = torch.randn(2, 4, s.height, s.width, dtype=torch.float64)
    cpu = render_and_grads(fv, tex, s, "warp", up)
    gpu = render_and_grads(fv.cuda(), tex.cuda(), s, "warp", up.cuda())
    assert gpu[0].device.type == "cuda"
    where = (gpu[0].cpu() - cpu[0]).abs() > 1e-9
    if where.any():  # say where, and what torch on the GPU gives there
        ref = render_and_grads(fv.cuda(), tex.cuda(), s, "torch", up.cuda())[0].cpu()
        idx = where.nonzero()[:8].tolist()
        rows = [(i, float(gpu[0][tuple(i)]), float(cpu[0][tuple(i)]), float(ref[tuple(i)])) for i in idx]
        pytest.fail(f"rgba differs at {int(where.sum())} values; (index, warp cuda, warp cpu, torch cuda): {rows}")
    for a, b, what in zip(gpu[1:], cpu[1:], ("d/d face_vertices", "d/d textures")):
        _close(a.cpu(), b, 1e-10, 1e-9, f"{what}: cuda vs cpu")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_setup_kernels_match_binning(dtype, device):
    """The warp kernels' grown boxes, pixel ranges and tile lists equal binning's torch versions
    exactly: faces off screen, straddling the border, behind the camera, degenerate, non-square."""
    if device == "cuda" and not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    from renderers.backends.warp import backend
    from renderers.backends.warp import kernels as K

    g = torch.Generator().manual_seed(3)
    b, f = 3, 300
    fv = torch.rand(b, f, 3, 3, generator=g, dtype=torch.float64) * 3.0 - 1.5
    fv[..., 2] = fv[..., 2] + 1.6  # some corners at z <= 0
    fv[0, :20] = fv[0, :20, :1]  # faces shrunk to a point
    fv[1, 5:25, :, :2] *= 0.02  # tiny faces in the middle
    fv = fv.to(dtype).to(device)
    s = RasterSettings(image_size=(37, 53), sigma=3e-4)
    setup = backend._Setup(fv, s, backend._Launcher(fv.device), K.kernels(backend._scalar(dtype)))
    xlo, xhi, ylo, yhi, _ = binning.face_boxes(fv, s)
    assert torch.equal(setup.boxes, torch.stack((xlo, xhi, ylo, yhi), -1).reshape(-1))
    ranges = torch.stack(binning.face_pixel_ranges(fv, s), -1).reshape(-1).to(torch.int32)
    assert torch.equal(setup.ranges, ranges)
    ref = binning.tile_bins(fv, s, tile_size=backend.TILE_SIZE)
    got = setup.bins
    assert (got.tiles_x, got.tiles_y, got.tile_size) == (ref.tiles_x, ref.tiles_y, ref.tile_size)
    assert torch.equal(got.offsets, ref.offsets) and torch.equal(got.faces, ref.faces)
    assert ref.faces.numel() > 0 and (ranges.reshape(-1, 4)[:, 1] < ranges.reshape(-1, 4)[:, 0]).any()


@pytest.mark.parametrize("rows", [1, 2])
@pytest.mark.parametrize("mode", [MODES[0], MODES[-1], ("euclidean", "sum", "hard", "surface", False)], ids=_mode_id)
def test_backward_row_bands_match_one_thread_per_face(mode, rows, monkeypatch):
    """The CUDA layout of the backward (one thread per face and band of ``rows`` rows, each into its
    own slot, then ``band_sum`` in band order) run on the CPU gives the gradients of one thread per
    face, to rounding, and the same bits on every run (float32, threads over the faces)."""
    from renderers.backends.warp import backend

    s = settings_for(mode, image_size=(20, 24))
    fv, tex = scene(b=2, f=12, texture_type=mode[3], seed=5, spread=1.2)
    up = torch.randn(2, 4, 20, 24, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    whole = render_and_grads(fv, tex, s, "warp", up)
    calls = []
    real_band_sum = backend._band_sum
    monkeypatch.setattr(backend, "_rows_per_thread", lambda height, device: rows)
    monkeypatch.setattr(backend, "_band_sum", lambda *a: calls.append(a[5]) or real_band_sum(*a))
    banded = render_and_grads(fv, tex, s, "warp", up)
    assert calls == [rows, rows]  # the banded path ran, for the corners and the texture
    assert torch.equal(whole[0], banded[0])
    for a, b, what in zip(banded[1:], whole[1:], ("d/d face_vertices", "d/d textures")):
        assert b.abs().sum() > 0
        _close(a, b, 1e-12, 1e-10, what)
    monkeypatch.setattr(backend, "threads", lambda: 3)
    monkeypatch.setattr(backend, "_MIN_SPLIT_WORK", 0)  # split the launches over the 3 threads
    f32 = [render_and_grads(fv.float(), tex.float(), s, "warp", up.float()) for _ in range(3)]
    for other in f32[1:]:
        for a, b in zip(f32[0], other):
            assert torch.equal(a, b)
