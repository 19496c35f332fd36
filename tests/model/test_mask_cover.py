"""mask_cover_loss: the one-sided Chamfer from mask pixels to projected vertices."""

import pytest
import torch

import renderers.sampling
from vmr.model.losses import mask_cover_loss


def _grid_points(size: int, stride: int) -> torch.Tensor:
    r = torch.arange(stride // 2, size, stride, dtype=torch.float64)
    vv, uu = torch.meshgrid(r, r, indexing="ij")
    return renderers.sampling.pixel_to_ndc(torch.stack([uu, vv], -1).reshape(-1, 2), size)


def test_zero_when_every_mask_pixel_has_a_vertex():
    size = 32
    mask = torch.zeros(1, size, size, dtype=torch.float64)
    mask[0, 8:20, 4:28] = 1
    pts = _grid_points(size, 1)[None]  # a vertex on every pixel centre
    assert float(mask_cover_loss(pts, mask)) == pytest.approx(0.0, abs=1e-12)


def test_uncovered_region_costs_and_pulls_the_nearest_vertex_towards_it():
    size = 32
    mask = torch.zeros(1, size, size, dtype=torch.float64)
    mask[0, 14:18, 2:30] = 1  # a horizontal bar ("wings")
    # vertices cover only the bar's centre
    pts = torch.tensor([[[0.0, 0.0], [0.05, 0.0], [-0.05, 0.0]]], dtype=torch.float64, requires_grad=True)
    loss = mask_cover_loss(pts, mask)
    assert float(loss.detach()) > 0.1
    loss.backward()
    # descent moves the right vertex right and the left vertex left (towards the uncovered tips)
    assert float(pts.grad[0, 1, 0]) < 0 and float(pts.grad[0, 2, 0]) > 0
    assert torch.isfinite(pts.grad).all()


def test_matches_brute_force_and_batch_mean():
    torch.manual_seed(0)
    size = 16
    mask = (torch.rand(2, size, size) > 0.6).double()
    pts = torch.rand(2, 7, 2, dtype=torch.float64) * 2 - 1
    grid = _grid_points(size, 1)
    want = []
    for b in range(2):
        w = mask[b].flatten() > 0.5
        d2 = ((grid[w][:, None] - pts[b][None]) ** 2).sum(-1).min(1).values
        want.append(d2.mean())
    got = mask_cover_loss(pts, mask, max_points=size * size)
    assert float(got) == pytest.approx(float(torch.stack(want).mean()), rel=1e-12)


def test_empty_mask_is_zero_and_bad_shapes_raise():
    pts = torch.zeros(1, 3, 2)
    assert float(mask_cover_loss(pts, torch.zeros(1, 8, 8))) == 0.0
    with pytest.raises(ValueError, match="points"):
        mask_cover_loss(torch.zeros(2, 3, 2), torch.zeros(1, 8, 8))
    with pytest.raises(ValueError, match="points"):
        mask_cover_loss(torch.zeros(1, 3, 3), torch.zeros(1, 8, 8))
