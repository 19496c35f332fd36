"""vmr.eval.iou: hard and soft mask IoU, and silhouette IoU of meshes through any camera."""

import math

import pytest
import torch

from renderers import cameras as C
from vmr.eval import mask_iou, silhouette_iou, silhouette_masks, soft_iou
from vmr.fit import make_cameras
from vmr.shapes import default_target, icosphere


def test_mask_iou_values():
    pred = torch.tensor([[[1, 1, 0, 0]], [[0, 0, 0, 0]], [[1, 0, 0, 0]]], dtype=torch.bool)
    target = torch.tensor([[[1, 0, 1, 0]], [[0, 0, 0, 0]], [[0, 1, 0, 0]]], dtype=torch.bool)
    iou = mask_iou(pred, target)
    assert iou.shape == (3,) and iou.dtype == torch.float64
    assert iou.tolist() == pytest.approx([1 / 3, 1.0, 0.0])  # two empty masks agree exactly


def test_mask_iou_thresholds_floats():
    pred = torch.tensor([[[0.2, 0.6, 0.9]]])
    target = torch.tensor([[[0.0, 1.0, 1.0]]])
    assert mask_iou(pred, target).item() == pytest.approx(1.0)
    assert mask_iou(pred, target, threshold=0.7).item() == pytest.approx(0.5)


def test_soft_iou_matches_hard_on_binary_and_has_gradients():
    g = torch.Generator().manual_seed(0)
    a = (torch.rand(4, 9, 7, generator=g) > 0.5).double()
    b = (torch.rand(4, 9, 7, generator=g) > 0.5).double()
    torch.testing.assert_close(soft_iou(a, b), mask_iou(a, b))
    p = torch.rand(4, 9, 7, generator=g, dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda x: soft_iou(x, b), (p,))


def test_shape_and_dtype_errors_name_the_argument():
    with pytest.raises(ValueError, match="target"):
        mask_iou(torch.zeros(2, 4, 4), torch.zeros(2, 4, 5))
    with pytest.raises(ValueError, match="pred"):
        mask_iou(torch.zeros(4, 4), torch.zeros(4, 4))
    with pytest.raises(TypeError, match="floating dtype"):
        soft_iou(torch.zeros(1, 2, 2), torch.zeros(1, 2, 2, dtype=torch.float64))


def _mesh():
    v, f, _ = default_target(2)
    return torch.as_tensor(v), torch.as_tensor(f)


def _weak_cameras(n: int) -> C.WeakPerspectiveCamera:
    q = C.view_quaternion(torch.linspace(0, 2 * math.pi, n + 1)[:n], torch.full((n,), 0.3))
    return C.WeakPerspectiveCamera(torch.full((n,), 0.7), torch.zeros(n, 2), q)


@pytest.mark.parametrize("kind", ["perspective", "weak"])
def test_silhouette_iou_through_any_camera(kind):
    v, f = _mesh()
    cams = make_cameras(5, 32, "cpu") if kind == "perspective" else _weak_cameras(5)
    same = silhouette_iou(v, f, v, f, cams, 32)
    assert same.shape == (5,) and same.tolist() == [1.0] * 5
    masks = silhouette_masks(v, f, cams, 32)
    assert masks.shape == (5, 32, 32) and 0.1 < masks.float().mean() < 0.9  # the mesh is in view
    sv, sf = (torch.as_tensor(a) for a in icosphere(2, radius=0.9))
    other = silhouette_iou(v, f, sv, sf, cams, 32)  # another topology
    assert ((other > 0.3) & (other < 1.0)).all()
    shifted = silhouette_iou(v, f, v + torch.tensor([0.3, 0.0, 0.0]), f, cams, 32)
    assert (shifted < same).all()


def test_silhouette_masks_batch_of_meshes_with_one_camera():
    v, f = _mesh()
    verts = torch.stack((v, 0.5 * v))  # (2, V, 3), one camera
    masks = silhouette_masks(verts, f, make_cameras(1, 24, "cpu"), (24, 20))
    assert masks.shape == (2, 24, 20)
    assert masks[1].sum() < masks[0].sum()
