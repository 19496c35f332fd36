"""Sampling images at the renderer's NDC points: pixel centres round-trip, the y flip, the
renderer's own pixel grid for non-square images, and the UV sampler's different convention."""

import pytest
import torch

import renderers
from renderers import sampling as S
from renderers.textures import sample_uv_image

F64 = torch.float64
SIZES = [(5, 7), (7, 5), (6, 6)]


def _centres(h, w, dtype=F64):
    """(H*W, 2) pixel coordinates (u, v) = (c, r) of every pixel centre, row-major."""
    r, c = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    return torch.stack((c.reshape(-1), r.reshape(-1)), -1)


@pytest.mark.parametrize("h, w", SIZES)
def test_pixel_centres_round_trip(h, w):
    uv = _centres(h, w)
    ndc = S.pixel_to_ndc(uv, (h, w))
    s = min(h, w)
    torch.testing.assert_close(ndc[:, 0], (2 * uv[:, 0] + 1 - w) / s, rtol=0, atol=0)  # the spec's formula
    torch.testing.assert_close(ndc[:, 1], (h - 1 - 2 * uv[:, 1]) / s, rtol=0, atol=0)
    torch.testing.assert_close(S.ndc_to_pixel(ndc, (h, w)), uv, rtol=0, atol=1e-12)
    grid = S.ndc_to_grid(ndc, (h, w))  # grid_sample's own pixel centres (align_corners=False)
    torch.testing.assert_close(grid[:, 0], (2 * uv[:, 0] + 1 - w) / w)
    torch.testing.assert_close(grid[:, 1], (2 * uv[:, 1] + 1 - h) / h)
    image = torch.randn(2, 3, h, w, dtype=F64)
    out = S.sample_at_ndc(image, ndc.expand(2, -1, -1))
    assert out.shape == (2, h * w, 3)
    torch.testing.assert_close(out, image.flatten(2).transpose(1, 2), rtol=0, atol=1e-12)
    nearest = S.sample_at_ndc(image.float(), ndc.float().expand(2, -1, -1), mode="nearest")
    assert torch.equal(nearest, image.float().flatten(2).transpose(1, 2))


def test_y_is_up_and_outside_points_take_the_border():
    image = torch.arange(12, dtype=F64).reshape(1, 1, 3, 4)  # value = 4 r + c
    s = 3
    top_left = torch.tensor([[[(1 - 4) / s, (3 - 1) / s]]], dtype=F64)
    assert float(S.sample_at_ndc(image, top_left)) == pytest.approx(0.0, abs=1e-12)
    far = torch.tensor([[[10.0, 10.0], [-10.0, -10.0]]], dtype=F64)
    torch.testing.assert_close(S.sample_at_ndc(image, far)[0, :, 0], torch.tensor([3.0, 8.0], dtype=F64))
    # halfway between two pixel centres along x: the mean (bilinear)
    mid = torch.tensor([[[(2 * 0.5 + 1 - 4) / s, (3 - 1) / s]]], dtype=F64)
    assert float(S.sample_at_ndc(image, mid)) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("h, w", [(12, 20), (20, 12)])
def test_matches_the_rasterizers_pixel_grid(h, w):
    """A tiny triangle around the NDC centre of pixel (r, c), hard-rasterized, covers exactly that pixel,
    and sample_at_ndc reads the render back there."""
    r, c = 3, 8
    p = S.pixel_to_ndc(torch.tensor([[float(c), float(r)]], dtype=F64), (h, w))[0]
    e = 0.2 / min(h, w)  # well inside one pixel
    tri = torch.stack((p + torch.tensor([-e, -e], dtype=F64), p + torch.tensor([e, -e], dtype=F64),
                       p + torch.tensor([0.0, e], dtype=F64)))  # fmt: skip
    fv = torch.cat((tri, torch.full((3, 1), 5.0, dtype=F64)), -1)[None, None]
    rgba = renderers.rasterize(fv, torch.ones(1, 1, 3, 3, dtype=F64), image_size=(h, w), dist_mode="hard",
                               alpha_mode="hard", texture_type="vertex")  # fmt: skip
    alpha = rgba[0, 3]
    assert alpha.sum() == 1 and alpha[r, c] == 1
    assert float(S.sample_at_ndc(rgba, p[None, None])[0, 0, 3]) == pytest.approx(1.0, abs=1e-12)


def test_gradients_reach_image_and_points():
    image = torch.randn(1, 2, 6, 9, dtype=F64, requires_grad=True)
    pts = (0.8 * torch.rand(1, 4, 2, dtype=F64) - 0.4).requires_grad_()
    assert torch.autograd.gradcheck(lambda i, p: S.sample_at_ndc(i, p), (image, pts))


def test_sampling_errors_name_the_argument():
    image = torch.zeros(2, 3, 4, 4)
    with pytest.raises(ValueError, match=r"points: expected shape \(B, N, 2\) with B=2"):
        S.sample_at_ndc(image, torch.zeros(1, 5, 2))
    with pytest.raises(TypeError, match="points: dtype torch.float64 differs from image's torch.float32"):
        S.sample_at_ndc(image, torch.zeros(2, 5, 2, dtype=F64))
    with pytest.raises(ValueError, match="mode='bicubic'"):
        S.sample_at_ndc(image, torch.zeros(2, 5, 2), mode="bicubic")
    with pytest.raises(ValueError, match=r"image: expected shape \(B, C, H, W\)"):
        S.sample_at_ndc(torch.zeros(3, 4, 4), torch.zeros(2, 5, 2))
    with pytest.raises(ValueError, match="image_size=0"):
        S.ndc_to_grid(torch.zeros(3, 2), 0)


def test_uv_sampler_is_v_up_over_the_whole_texture():
    """sample_uv_image's documented convention: texel (r, c) of an Huv x Wuv map sits at
    u = (c + 1/2) / Wuv, v = 1 - (r + 1/2) / Huv (v up from the bottom edge, [0, 1] on each side)."""
    huv, wuv = 4, 6
    tex = torch.randn(1, 3, huv, wuv, dtype=F64)
    uv = _centres(huv, wuv)
    uvs = torch.stack(((uv[:, 0] + 0.5) / wuv, 1 - (uv[:, 1] + 0.5) / huv), -1)[:, None]  # (F = Huv*Wuv, T = 1, 2)
    out = sample_uv_image(tex, uvs)
    torch.testing.assert_close(out[0, :, 0], tex.flatten(2)[0].T, rtol=0, atol=1e-12)
