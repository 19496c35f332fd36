"""Analytic cases every backend must reproduce exactly (spec steps 1-9)."""

import math

import numpy as np
import pytest
import torch

import renderers
from tests.helpers import pixel_centre, rasterize, sigmoid, zbuffer

BIG = [[-3.0, -3.0], [3.0, -3.0], [0.0, 3.0]]  # counter-clockwise, covers the whole image


def tri(corners, z, dtype=torch.float64):
    v = torch.tensor([[x, y, zz] for (x, y), zz in zip(corners, z if isinstance(z, list) else [z] * 3)], dtype=dtype)
    return v


def scene(faces, colours, dtype=torch.float64):
    fv = torch.stack(faces).unsqueeze(0).to(dtype)
    tex = torch.tensor(colours, dtype=dtype).view(1, len(faces), 1, 3).expand(1, len(faces), 3, 3).contiguous()
    return fv, tex


def test_deep_inside_large_triangle(backend, dtype):
    s = renderers.RasterSettings(image_size=16, sigma=1e-4, gamma=1e-4, texture_type="vertex")
    fv, tex = scene([tri(BIG, 2.0)], [[0.2, 0.5, 0.8]], dtype)
    out = rasterize(fv, tex, s, renderer=backend)
    centre = out[0, :, 4:12, 4:12]
    assert torch.allclose(centre[3], torch.ones_like(centre[3]), atol=1e-6)
    expect = torch.tensor([0.2, 0.5, 0.8], dtype=dtype).view(3, 1, 1)
    assert torch.allclose(centre[:3], expect.expand_as(centre[:3]), atol=1e-5)


@pytest.mark.parametrize("d", [0.02, 0.05, 0.08])
def test_alpha_at_known_distance_outside_edge(backend, d):
    sigma = 1e-3
    s = renderers.RasterSettings(image_size=(9, 11), sigma=sigma, gamma=1e-2, texture_type="vertex")
    c = 7
    xp, _ = pixel_centre(0, c, s)
    xe = xp - d  # vertical edge at x = xe, the triangle lies to its left
    fv, tex = scene([tri([[xe, -5.0], [xe, 5.0], [xe - 10.0, 0.0]], 2.0)], [[1.0, 1.0, 1.0]])
    out = rasterize(fv, tex, s, renderer=backend)
    expect = sigmoid(-d * d / sigma)
    assert d * d < s.threshold
    torch.testing.assert_close(out[0, 3, :, c], torch.full((9,), expect, dtype=torch.float64), atol=1e-9, rtol=0)
    # inside at the same distance: sigmoid(+d^2/sigma)
    fv2, _ = scene([tri([[xp + d, -5.0], [xp + d, 5.0], [xp + d - 10.0, 0.0]], 2.0)], [[1.0, 1.0, 1.0]])
    out2 = rasterize(fv2, tex, s, renderer=backend)
    torch.testing.assert_close(out2[0, 3, :, c], torch.full((9,), sigmoid(d * d / sigma), dtype=torch.float64),
                               atol=1e-9, rtol=0)  # fmt: skip


def test_beyond_sqrt_threshold_is_background(backend):
    s = renderers.RasterSettings(image_size=(9, 11), sigma=1e-3, gamma=1e-2, texture_type="vertex",
                                 background=(0.3, 0.6, 0.9))  # fmt: skip
    c = 7
    xp, _ = pixel_centre(0, c, s)
    for gap in (1.001 * s.sqrt_threshold, 1.5 * s.sqrt_threshold):
        xe = xp - gap
        fv, tex = scene([tri([[xe, -5.0], [xe, 5.0], [xe - 10.0, 0.0]], 2.0)], [[1.0, 0.0, 0.0]])
        out = rasterize(fv, tex, s, renderer=backend)
        assert torch.all(out[0, 3, :, c:] == 0)
        bg = torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64).view(3, 1)
        torch.testing.assert_close(out[0, :3, :, c:], bg.expand(3, 9).unsqueeze(-1).expand(3, 9, 4), atol=1e-12, rtol=0)


def test_nearer_face_dominates_as_gamma_shrinks(backend):
    far, near = tri(BIG, 3.0), tri(BIG, 2.0)
    fv, tex = scene([far, near], [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # far face has the lower index
    errors = []
    for gamma in (1e-1, 1e-2, 1e-3, 1e-4):
        s = renderers.RasterSettings(image_size=8, sigma=1e-4, gamma=gamma, texture_type="vertex")
        out = rasterize(fv, tex, s, renderer=backend)
        errors.append(float((out[0, :3, 2:6, 2:6] - torch.tensor([0.0, 0.0, 1.0]).view(3, 1, 1).double()).abs().max()))
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-9 and errors[0] > 1e-2


def test_back_faces_vanish_from_rgb_but_count_in_alpha(backend):
    cw = tri([BIG[0], BIG[2], BIG[1]], 2.0)  # clockwise on screen: back-facing
    fv, tex = scene([cw], [[0.9, 0.1, 0.4]])
    bg = (0.25, 0.5, 0.75)
    s = renderers.RasterSettings(image_size=8, sigma=1e-4, gamma=1e-4, texture_type="vertex", background=bg)
    out = rasterize(fv, tex, s, renderer=backend)
    assert torch.allclose(out[0, 3], torch.ones(8, 8, dtype=torch.float64), atol=1e-6)
    assert torch.allclose(out[0, :3], torch.tensor(bg, dtype=torch.float64).view(3, 1, 1).expand(3, 8, 8), atol=1e-12)
    out2 = rasterize(fv, tex, s.replace(double_sided=True), renderer=backend)
    expect = torch.tensor([0.9, 0.1, 0.4], dtype=torch.float64).view(3, 1, 1).expand(3, 4, 4)
    assert torch.allclose(out2[0, :3, 2:6, 2:6], expect, atol=1e-6)


def _spec_texel(w, r):
    """Step 7 in numpy: texel of clipped, normalized barycentrics w (3,)."""
    i = min(max(math.floor(w[0] * r), 0), r - 1)
    j = min(max(math.floor(w[1] * r), 0), r - 1)
    return j * r + i if (r - 1 - i - j) <= w[2] * r else (r - 1 - j) * r + (r - 1 - i)


@pytest.mark.parametrize("r", [1, 2, 3, 5])
def test_surface_texel_selection(backend, r):
    s = renderers.RasterSettings(image_size=(23, 29), sigma=1e-5, gamma=1e-4, rgb_mode="hard", texture_type="surface")
    corners = np.array([[-0.83, -0.71], [0.77, -0.52], [-0.12, 0.91]])
    fv = torch.tensor([[[*corners[k], 2.0] for k in range(3)]], dtype=torch.float64).unsqueeze(0)
    codes = torch.arange(r * r, dtype=torch.float64) / (r * r)
    tex = torch.stack((codes, 1 - codes, codes * 0.5), -1).view(1, 1, r * r, 3)
    out = rasterize(fv, tex, s, renderer=backend)
    (x0, y0), (x1, y1), (x2, y2) = corners
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    wrong, inside = 0, 0
    for row in range(s.height):
        for col in range(s.width):
            px, py = pixel_centre(row, col, s)
            w = np.array([
                ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area,
                ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area,
                ((x0 - px) * (y1 - py) - (x1 - px) * (y0 - py)) / area,
            ])  # fmt: skip
            if not np.all((w >= 0) & (w <= 1)):
                continue
            inside += 1
            k = _spec_texel(w / w.sum(), r)
            wrong += int(abs(float(out[0, 0, row, col]) - k / (r * r)) > 1e-12)
    assert inside > 100
    assert wrong <= 2, f"{wrong} of {inside} pixels picked another texel"


def test_hard_zbuffer_depth_and_face_index(backend):
    left = tri([[-0.9, -0.9], [0.3, -0.9], [-0.9, 0.9]], 3.0)
    right = tri([[-0.3, -0.9], [0.9, -0.9], [0.9, 0.9]], 2.0)
    twin = tri([[-0.3, -0.9], [0.9, -0.9], [0.9, 0.9]], 2.0)  # identical to "right": lower index must win
    behind = tri(BIG, 0.5)  # nearer than near = 1: never wins, but counts in alpha
    fv = torch.stack([behind, left, right, twin]).unsqueeze(0)
    s = renderers.RasterSettings(image_size=16, sigma=1e-5)
    depth, index = zbuffer(fv, s, renderer=backend)
    assert index.dtype == torch.int64 and depth.shape == (1, 16, 16)
    for row in range(16):
        for col in range(16):
            px, py = pixel_centre(row, col, s)
            in_left = px >= -0.9 and py >= -0.9 and (px + 0.9) / 1.2 + (py + 0.9) / 1.8 <= 1
            in_right = px <= 0.9 and py >= -0.9 and py + 0.9 <= (px + 0.3) * 1.8 / 1.2
            want = 2 if in_right else (1 if in_left else -1)
            assert int(index[0, row, col]) == want, (row, col)
            assert float(depth[0, row, col]) == pytest.approx({2: 2.0, 1: 3.0, -1: -1.0}[want], abs=1e-12)
    tex = torch.ones(1, 4, 3, 3, dtype=torch.float64)
    alpha = rasterize(fv, tex, s.replace(texture_type="vertex"), renderer=backend)[0, 3]
    assert torch.allclose(alpha, torch.ones_like(alpha), atol=1e-6)


def test_faces_behind_the_camera_are_skipped(backend):
    bad = tri(BIG, [2.0, 2.0, -1.0])  # one corner behind the camera
    fv, tex = scene([bad], [[1.0, 1.0, 1.0]])
    fv.requires_grad_(True)
    s = renderers.RasterSettings(image_size=8, sigma=1e-4, gamma=1e-4, texture_type="vertex")
    out = rasterize(fv, tex, s, renderer=backend)
    assert torch.all(out == 0)
    out.sum().backward()
    assert fv.grad is None or torch.all(fv.grad == 0)
