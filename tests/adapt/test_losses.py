"""The swap losses: derangements, identical frames give the plain loss, swapping matters, gradients, detach."""

import pytest
import torch

from renderers.cameras import WeakPerspectiveCamera
from tests.model.tiny import tiny_model
from vmr.adapt.losses import base_invariance_loss, derangement, inverse_permutation, texture_invariance_loss
from vmr.model.losses import mask_loss, texture_loss
from vmr.model.objective import Objective, ObjectiveConfig

S = 32


@pytest.fixture(scope="module")
def scene():
    model = tiny_model()
    objective = Objective(ObjectiveConfig(renderer="torch"), model, S)
    return model, objective


def _camera(b, scale=0.7):
    g = torch.Generator().manual_seed(3)
    q = torch.nn.functional.normalize(torch.tensor([1.0, 0.1, 0.3, 0.0]) + 0.05 * torch.randn(b, 4, generator=g), dim=1)
    return WeakPerspectiveCamera(torch.full((b,), scale), 0.05 * torch.randn(b, 2, generator=g), q)


def _texture(model, b, seed):
    g = torch.Generator().manual_seed(seed)
    f, t = model.table.shape[:2]
    return torch.rand(b, f, t, 3, generator=g)


@pytest.mark.parametrize("n", [2, 3, 5, 8, 16])
def test_derangement_is_a_permutation_without_fixed_point(n):
    g = torch.Generator().manual_seed(n)
    for _ in range(20):
        p = derangement(n, g)
        assert sorted(p.tolist()) == list(range(n))
        assert not bool((p == torch.arange(n)).any())
        assert torch.equal(p[inverse_permutation(p)], torch.arange(n))


def test_derangement_is_a_function_of_the_generator_and_varies():
    draws = [derangement(6, torch.Generator().manual_seed(s)).tolist() for s in range(12)]
    assert draws[0] == derangement(6, torch.Generator().manual_seed(0)).tolist()
    assert len({tuple(d) for d in draws}) > 3  # not one fixed cycle
    assert derangement(2, torch.Generator().manual_seed(1)).tolist() == [1, 0]
    with pytest.raises(ValueError, match="n=1"):
        derangement(1)


def _frames(model, objective, verts, camera, texture):
    """Images rendered from each frame's own mesh, camera and texture, and their hard masks."""
    with torch.no_grad():
        rgba = objective.renderer(verts, model.faces, texture, camera)
    return rgba[:, :3].contiguous(), (rgba[:, 3] > 0.5).float()


def test_texture_invariance_of_identical_frames_is_the_plain_texture_loss(scene):
    model, objective = scene
    b = 4
    verts = model.template_vertices[None].expand(b, -1, -1).contiguous()
    camera = _camera(1).__getitem__([0] * b)
    texture = _texture(model, 1, 0).expand(b, -1, -1, -1).contiguous()
    images = torch.rand(b, 3, S, S, generator=torch.Generator().manual_seed(1))[:1].expand(b, -1, -1, -1)
    masks = torch.ones(b, S, S)
    perm = derangement(b, torch.Generator().manual_seed(0))
    swap = texture_invariance_loss(objective.renderer, objective.perceptual, verts, model.faces, camera, texture,
                                   images, masks, perm)
    plain = texture_loss(objective.renderer(verts, model.faces, texture, camera)[:, :3], images, masks,
                         objective.perceptual)["loss"]
    assert float(plain) > 0.05  # random image vs render: a real distance
    torch.testing.assert_close(swap, plain, rtol=1e-5, atol=1e-6)


def test_texture_invariance_sees_the_swapped_texture(scene):
    """Frames that match their own texture exactly: the plain loss is ~0, the swapped one is not."""
    model, objective = scene
    b = 3
    verts = model.template_vertices[None].expand(b, -1, -1).contiguous()
    camera = _camera(b)
    texture = _texture(model, b, 5)
    images, masks = _frames(model, objective, verts, camera, texture)
    plain = texture_loss(objective.renderer(verts, model.faces, texture, camera)[:, :3], images, masks,
                         objective.perceptual)["loss"]
    perm = derangement(b, torch.Generator().manual_seed(0))
    swap = texture_invariance_loss(objective.renderer, objective.perceptual, verts, model.faces, camera, texture,
                                   images, masks, perm)
    assert float(plain) < 1e-4
    assert float(swap) > 0.05


def test_texture_invariance_trains_the_texture_not_the_shape_or_camera(scene):
    model, objective = scene
    b = 3
    verts = model.template_vertices[None].expand(b, -1, -1).clone().requires_grad_(True)
    cam_vec = _camera(b).to_vector().clone().requires_grad_(True)
    camera = WeakPerspectiveCamera.from_vector(cam_vec)
    texture = _texture(model, b, 2).requires_grad_(True)
    images, masks = _frames(model, objective, verts.detach(), camera, _texture(model, b, 9))
    perm = derangement(b, torch.Generator().manual_seed(4))
    texture_invariance_loss(objective.renderer, objective.perceptual, verts, model.faces, camera, texture, images,
                            masks, perm).backward()
    assert texture.grad is not None and float(texture.grad.abs().sum()) > 0
    for i in range(b):  # every frame's texture is used by its partner
        assert float(texture.grad[i].abs().sum()) > 0
    assert verts.grad is None and cam_vec.grad is None


def _shapes(model, b):
    g = torch.Generator().manual_seed(7)
    base = model.template_vertices[None] * (1 + 0.3 * torch.rand(b, 1, 3, generator=g))
    dV = 0.05 * torch.randn(b, *model.template_vertices.shape, generator=g)
    return base, dV


def test_base_invariance_of_identical_frames_is_the_plain_mask_loss(scene):
    model, objective = scene
    b = 4
    base, dV = _shapes(model, 1)
    base, dV = base.expand(b, -1, -1).contiguous(), dV.expand(b, -1, -1).contiguous()
    camera = _camera(1).__getitem__([0] * b)
    masks = torch.zeros(b, S, S)
    masks[:, 6:26, 10:22] = 1
    perm = derangement(b, torch.Generator().manual_seed(0))
    swap = base_invariance_loss(objective.renderer, base, dV, model.faces, camera, masks, perm)
    plain = mask_loss(objective.renderer.silhouette(base + dV, model.faces, camera), masks)
    assert 0.05 < float(plain) < 0.95
    torch.testing.assert_close(swap, plain, rtol=1e-5, atol=1e-6)


def test_base_invariance_sees_the_swapped_base_and_its_gradients_follow_the_detach_flag(scene):
    model, objective = scene
    b = 3
    base, dV = _shapes(model, b)
    camera = _camera(b)
    with torch.no_grad():
        masks = (objective.renderer.silhouette(base + dV, model.faces, camera) > 0.5).float()
    perm = derangement(b, torch.Generator().manual_seed(2))
    plain = mask_loss(objective.renderer.silhouette(base + dV, model.faces, camera), masks)
    swap = base_invariance_loss(objective.renderer, base, dV, model.faces, camera, masks, perm)
    assert float(swap) > float(plain) + 0.02  # the partner's base shape does not fit this frame's mask
    for detach in (False, True):
        base_p, dV_p = base.clone().requires_grad_(True), dV.clone().requires_grad_(True)
        cam_vec = camera.to_vector().clone().requires_grad_(True)
        loss = base_invariance_loss(objective.renderer, base_p, dV_p, model.faces,
                                    WeakPerspectiveCamera.from_vector(cam_vec), masks, perm, detach=detach)
        loss.backward()
        assert float(dV_p.grad.abs().sum()) > 0
        if detach:
            assert base_p.grad is None and cam_vec.grad is None
        else:
            assert float(base_p.grad.abs().sum()) > 0 and float(cam_vec.grad.abs().sum()) > 0


def test_bad_permutations_are_refused(scene):
    model, objective = scene
    base, dV = _shapes(model, 3)
    masks = torch.zeros(3, S, S)
    for perm in (torch.tensor([0, 0, 1]), torch.tensor([1, 0]), torch.tensor([1.0, 2.0, 0.0])):
        with pytest.raises(ValueError, match="perm"):
            base_invariance_loss(objective.renderer, base, dV, model.faces, _camera(3), masks, perm)
