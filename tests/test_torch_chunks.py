"""The torch backend's chunked path (pairs split by memory budget, each chunk recomputed in
backward under checkpointing) computes exactly what the one-chunk path does."""

import pytest
import torch

import renderers
from renderers import binning
from renderers.backends.torch import raster
from tests.helpers import random_soup, random_textures, rgba_and_grads


@pytest.mark.parametrize("mode", [dict(), dict(rgb_mode="hard", texture_type="vertex"),
                                  dict(alpha_mode="sum", dist_mode="barycentric"), dict(alpha_mode="hard")])  # fmt: skip
def test_many_chunks_equal_one(mode):
    s = renderers.RasterSettings(image_size=(15, 18), sigma=2e-3, gamma=2e-2, **mode)
    fv = random_soup(b=2, f=12, seed=8)
    tex = random_textures(fv, s)
    tiny = s.replace(chunk_mb=2e-3)  # a few hundred pairs per chunk
    assert len(raster._face_ranges(fv, tiny)) > 5 and len(raster._face_ranges(fv, s)) == 1
    upstream = torch.randn(2, 4, 15, 18, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    one = rgba_and_grads("torch", fv, tex, s, upstream)
    many = rgba_and_grads("torch", fv, tex, tiny, upstream)
    for a, b in zip(one, many):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)
    d1, i1 = renderers.zbuffer(fv, s)
    d2, i2 = renderers.zbuffer(fv, tiny)
    assert torch.equal(i1, i2) and torch.equal(d1, d2)


def test_chunk_faces_respects_budget():
    counts = torch.tensor([5, 5, 30, 1, 1, 1, 8])
    ranges = binning.chunk_faces(counts, 10)
    assert ranges[0] == (0, 2) and ranges[1] == (2, 3)  # a face over budget gets a range of its own
    assert ranges[-1][1] == 7 and all(a < b for a, b in ranges)
    assert all(int(counts[a:b].sum()) <= 10 or b - a == 1 for a, b in ranges)
