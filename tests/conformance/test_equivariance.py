"""Shifting every x by two pixel widths shifts the image by two pixels."""

import pytest
import torch

import renderers
from tests.helpers import random_soup, random_textures, rasterize


@pytest.mark.parametrize("mode", [dict(), dict(rgb_mode="hard"), dict(dist_mode="barycentric", alpha_mode="sum")])
def test_shift_by_two_pixels(backend, mode):
    s = renderers.RasterSettings(image_size=(20, 24), sigma=1e-3, gamma=1e-2, **mode)
    fv = random_soup(b=2, f=5, seed=2, span=0.45)
    tex = random_textures(fv, s)
    out = rasterize(fv, tex, s, renderer=backend)
    moved = fv.clone()
    moved[..., 0] += 2 * 2 / s.scale
    out2 = rasterize(moved, tex, s, renderer=backend)
    torch.testing.assert_close(out2[..., 2:], out[..., :-2], atol=1e-9, rtol=0)
    assert float(out[:, 3, :, :2].max()) < 1e-6 and float(out2[:, 3, :, :2].max()) < 1e-6
