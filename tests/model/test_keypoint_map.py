"""Canonical keypoint map on synthetic flows: the voted texel is recovered, occluded texels add nothing."""

import math

import numpy as np
import pytest
import torch
import trimesh

from renderers.textures import texel_barycentrics
from vmr.model.keypoint_map import KeypointMap, KeypointMapSettings


def pixel_to_grid(u, v, h, w):
    """Pixel coordinates (u right, v down, centre of column c at u = c) -> grid_sample (align_corners=False)."""
    return torch.stack(((2 * u + 1) / w - 1, (2 * v + 1) / h - 1), dim=-1)


def pixel_to_ndc(u, v, h, w):
    s = min(h, w)
    return torch.stack(((2 * u + 1 - w) / s, (h - 1 - 2 * v) / s), dim=-1)


def synthetic(n=40, k=5, f=80, r=3, size=64, seed=0, hidden=0.2):
    """Random flows; texel (face[k], texel[k]) samples keypoint k's annotated pixel in every image."""
    gen = torch.Generator().manual_seed(seed)
    t = r * r
    flow = torch.rand(n, f, t, 2, generator=gen) * 2 - 1
    uv = torch.rand(n, k, 2, generator=gen) * (size - 1)
    kp_vis = (torch.rand(n, k, generator=gen) > hidden).float()
    keypoints = torch.cat((pixel_to_ndc(uv[..., 0], uv[..., 1], size, size), kp_vis[..., None]), dim=-1)
    faces = torch.randperm(f, generator=gen)[:k]
    texels = torch.randint(0, t, (k,), generator=gen)
    flow[:, faces, texels] = pixel_to_grid(uv[..., 0], uv[..., 1], size, size)
    return flow, keypoints, faces, texels


def test_recovers_the_voted_texel():
    flow, keypoints, faces, texels = synthetic()
    kmap = KeypointMap(5, 80, 9, 64)
    visible = torch.ones(flow.shape[:3], dtype=torch.bool)
    kmap.accumulate(flow[:25], visible[:25], keypoints[:25])
    kmap.accumulate(flow[25:], visible[25:], keypoints[25:])  # batches add up
    face, bary = kmap.finalize()
    assert face.tolist() == faces.tolist()
    assert torch.equal(bary, texel_barycentrics(3)[texels])
    assert kmap.num_images == 40
    assert kmap.votes.tolist() == (keypoints[..., 2] > 0.5).sum(0).tolist()
    # each peak is at least the keypoint's votes (exp(0) = 1 per image where it is visible)
    assert torch.all(kmap.peak >= kmap.votes.double())


def test_occluded_texels_contribute_nothing():
    """A texel sampling the keypoint exactly but hidden in the z-buffer loses to a visible one 1 px off."""
    flow, keypoints, faces, texels = synthetic(seed=1, hidden=0.0)
    size, n = 64, flow.shape[0]
    exact_face, exact_texel = (faces + 1) % 80, texels
    kp_grid = flow[:, faces, texels]  # (N, K, 2): the keypoints' grid points
    flow[:, exact_face, exact_texel] = kp_grid
    flow[:, faces, texels] = kp_grid + torch.tensor([2.0 / size, 0.0])  # one pixel to the right
    visible = torch.ones(flow.shape[:3], dtype=torch.bool)
    visible[:, exact_face, exact_texel] = False
    kmap = KeypointMap(5, 80, 9, size)
    kmap.accumulate(flow, visible, keypoints)
    face, _ = kmap.finalize()
    assert face.tolist() == faces.tolist()
    assert torch.all(kmap.heat[torch.arange(5), exact_face, exact_texel] == 0)
    assert torch.allclose(kmap.peak, torch.full((5,), n * math.exp(-1 / (2 * 2.0**2)), dtype=torch.float64))
    visible[:] = True  # with every texel visible, the exact one wins
    kmap.reset()
    kmap.accumulate(flow, visible, keypoints)
    assert kmap.finalize()[0].tolist() == exact_face.tolist()


def test_hidden_keypoints_contribute_nothing_and_undefined_keypoints():
    flow, keypoints, faces, texels = synthetic(seed=2)
    keypoints[:, 2, 2] = 0  # keypoint 2 never annotated as visible
    kmap = KeypointMap(5, 80, 9, 64)
    kmap.accumulate(flow, torch.ones(flow.shape[:3], dtype=torch.bool), keypoints)
    face, bary = kmap.finalize()
    assert float(kmap.heat[2].abs().max()) == 0.0
    assert face[2] == -1 and torch.all(bary[2] == 0)
    assert kmap.defined.tolist() == [True, True, False, True, True]
    verts = torch.randn(3, 42, 3)
    pts = kmap.points(verts, torch.randint(0, 42, (80, 3)))
    assert torch.all(pts[:, 2] == 0)


@pytest.mark.parametrize("size", [(64, 64), (128, 128), (64, 96), (96, 64)])
def test_gaussian_in_pixels_scaled_with_the_image(size):
    """One image: the texel one sigma (2 px at 64 px, 4 px at 128 px) away from the keypoint gets exp(-1/2)."""
    h, w = size
    sigma = 2.0 * min(h, w) / 64
    kmap = KeypointMap(2, 3, 1, (h, w))
    assert kmap.sigma_px == sigma
    u, v = torch.tensor([10.0, 30.5]), torch.tensor([20.0, 7.25])
    keypoints = torch.cat((pixel_to_ndc(u, v, h, w), torch.ones(2, 1)), dim=-1)[None]
    # texel 0 of faces 0 / 1 / 2: sigma right of, sigma below, and 2 sigma diagonally from each keypoint
    offsets = torch.tensor([[sigma, 0.0], [0.0, sigma], [2 * sigma, 2 * sigma]])
    flow = torch.zeros(1, 3, 1, 2)
    flow[0, :, 0] = pixel_to_grid(u[0] + offsets[:, 0], v[0] + offsets[:, 1], h, w)
    kmap.accumulate(flow, torch.ones(1, 3, 1, dtype=torch.bool), keypoints)
    expected = torch.tensor([math.exp(-0.5), math.exp(-0.5), math.exp(-4.0)], dtype=torch.float64)
    assert torch.allclose(kmap.heat[0, :, 0], expected, rtol=1e-5)
    d2 = ((pixel_to_grid(u[1], v[1], h, w) - flow[0, :, 0]) * torch.tensor([w / 2, h / 2])).square().sum(-1)
    assert torch.allclose(kmap.heat[1, :, 0], torch.exp(-d2 / (2 * sigma**2)).double(), rtol=1e-5)


def test_chunking_does_not_change_the_heat():
    flow, keypoints, _, _ = synthetic(n=12, seed=3)
    visible = torch.rand(flow.shape[:3], generator=torch.Generator().manual_seed(4)) > 0.3
    whole, chunked = KeypointMap(5, 80, 9, 64), KeypointMap(5, 80, 9, 64, KeypointMapSettings(chunk_elements=100))
    whole.accumulate(flow, visible, keypoints)
    chunked.accumulate(flow, visible, keypoints)
    assert torch.allclose(whole.heat, chunked.heat, rtol=1e-12, atol=0)


def test_points_on_any_mesh_and_checkpoint():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    faces = torch.from_numpy(np.asarray(mesh.faces)).long()
    verts = torch.from_numpy(np.asarray(mesh.vertices)).float()[None].repeat(2, 1, 1)
    verts[1] *= torch.tensor([2.0, 0.5, 1.0])
    flow, keypoints, kfaces, texels = synthetic(f=faces.shape[0], r=2, seed=5)
    kmap = KeypointMap(5, faces.shape[0], 4, 64)
    kmap.accumulate(flow, torch.ones(flow.shape[:3], dtype=torch.bool), keypoints)
    face, bary = kmap.finalize()
    verts.requires_grad_(True)
    pts = kmap.points(verts, faces)
    w = texel_barycentrics(2)[texels]
    expected = torch.einsum("kc,bkcx->bkx", w, verts[:, faces[kfaces]])
    assert torch.allclose(pts, expected)
    pts.sum().backward()
    assert verts.grad is not None and float(verts.grad.abs().sum()) > 0
    state = kmap.state_dict()
    assert "heat" not in state and "heat" in kmap.state_dict(include_heat=True)
    loaded = KeypointMap(5, faces.shape[0], 4, 64)
    loaded.load_state_dict(state)
    assert torch.equal(loaded.points(verts, faces), pts)
    resumed = KeypointMap(5, faces.shape[0], 4, 64)
    resumed.load_state_dict(kmap.state_dict(include_heat=True))
    assert torch.equal(resumed.heat, kmap.heat) and resumed.finalize()[0].tolist() == face.tolist()
    with pytest.raises(ValueError, match="texels_per_face=4 does not match"):
        KeypointMap(5, faces.shape[0], 9, 64).load_state_dict(state)


def test_input_errors():
    kmap = KeypointMap(5, 80, 9, 64)
    flow, keypoints, _, _ = synthetic(n=4)
    visible = torch.ones(flow.shape[:3], dtype=torch.bool)
    with pytest.raises(RuntimeError, match="accumulate"):
        kmap.finalize()
    with pytest.raises(RuntimeError, match="finalize"):
        kmap.points(torch.zeros(1, 3, 3), torch.zeros(80, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="flow_image_coords"):
        kmap.accumulate(flow[:, :40], visible, keypoints)
    with pytest.raises(ValueError, match="keypoints"):
        kmap.accumulate(flow, visible, keypoints[:, :3])
    with pytest.raises(TypeError, match="visible"):
        kmap.accumulate(flow, visible.float(), keypoints)
    with pytest.raises(ValueError, match="not a square"):
        KeypointMap(5, 80, 8, 64)
    with pytest.raises(ValueError, match="sigma_px"):
        KeypointMapSettings(sigma_px=0.0)
