"""Losses: known values on hand-made inputs, reductions, finite gradients, the perceptual paths."""

import math

import numpy as np
import pytest
import torch

from vmr.model import losses as L


def _square_mask(size: int, lo: int, hi: int, b: int = 1) -> torch.Tensor:
    m = torch.zeros(b, size, size)
    m[:, lo:hi, lo:hi] = 1
    return m


def _finite_grad(x: torch.Tensor) -> bool:
    return x.grad is not None and bool(torch.isfinite(x.grad).all()) and bool(x.grad.abs().sum() > 0)


# ------------------------------------------------------------------------------------------ mask


def test_mask_loss_known_values():
    a = _square_mask(8, 0, 4)
    disjoint = _square_mask(8, 4, 8)
    assert float(L.mask_loss(a, a)) == 0.0
    assert float(L.mask_loss(a, disjoint)) == 1.0
    # 4x4 square vs a 4x8 band containing it: IoU = 16 / 32
    band = torch.zeros(1, 8, 8)
    band[:, 0:4, :] = 1
    assert float(L.mask_loss(a, band)) == pytest.approx(0.5)
    # per image, then the mean over the batch: (0 + 1) / 2, and (B, 1, H, W) is accepted
    batch = L.mask_loss(torch.cat((a, a)).unsqueeze(1), torch.cat((a, disjoint)).unsqueeze(1))
    assert float(batch) == pytest.approx(0.5)
    # soft values: p = 0.5 everywhere on a full mask: IoU = 0.5 * 64 / 64
    assert float(L.mask_loss(torch.full((1, 8, 8), 0.5), torch.ones(1, 8, 8))) == pytest.approx(0.5)


def test_mask_loss_gradient_and_errors():
    p = torch.rand(2, 8, 8, requires_grad=True)
    L.mask_loss(p, _square_mask(8, 2, 6, b=2)).backward()
    assert _finite_grad(p)
    with pytest.raises(ValueError, match="same shape"):
        L.mask_loss(torch.rand(2, 8, 8), torch.rand(2, 8, 9))
    with pytest.raises(ValueError, match="silhouette"):
        L.mask_loss(torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8))


# ------------------------------------------------------------------------------------- keypoints


def test_keypoint_loss_mean_unsquared_over_visible():
    target = torch.zeros(2, 3, 2)
    pred = torch.tensor([[[3.0, 4.0], [1.0, 0.0], [100.0, 0.0]], [[0.0, 2.0], [0.0, 0.0], [7.0, 7.0]]])
    visible = torch.tensor([[1, 1, 0], [1, 0, 0]], dtype=torch.bool)
    # visible distances 5, 1, 2 (unsquared), mean over the 3 visible keypoints of the batch
    assert float(L.keypoint_loss(pred, target, visible)) == pytest.approx(8 / 3)
    assert float(L.keypoint_loss(pred, target, torch.zeros(2, 3))) == 0.0
    x = pred.clone().requires_grad_(True)
    L.keypoint_loss(x, target, visible).backward()
    assert _finite_grad(x)
    assert torch.allclose(x.grad[0, 0], torch.tensor([0.6, 0.8]) / 3)  # unit direction / number visible
    assert torch.equal(x.grad[0, 2], torch.zeros(2))  # invisible: no gradient
    same = target.clone().requires_grad_(True)
    L.keypoint_loss(same, target, visible).backward()  # distance 0: gradient 0, not NaN
    assert bool(torch.isfinite(same.grad).all())
    with pytest.raises(ValueError, match="visible"):
        L.keypoint_loss(pred, target, visible[:, :2])


# --------------------------------------------------------------------------- distance transform


def _pixel_centre(c: int, n: int) -> float:
    return (2 * c + 1) / n - 1  # grid_sample, align_corners=False


def test_distance_transform_in_grid_units():
    mask = torch.zeros(1, 8, 16)
    mask[:, :, :4] = 1  # the left quarter (columns 0-3)
    dt = L.mask_distance_transform(mask)
    assert dt.shape == (1, 1, 8, 16)
    assert float(dt[..., :4].abs().max()) == 0.0  # inside: 0
    # column 10 is 7 pixels right of column 3; a pixel is 2/16 grid units wide
    assert torch.allclose(dt[0, 0, :, 10], torch.full((8,), 7 * 2 / 16))
    # an anisotropic case: a single mask pixel, the corner 3 rows and 5 columns away
    one = torch.zeros(1, 1, 8, 16)
    one[..., 0, 0] = 1
    d = L.mask_distance_transform(one)[0, 0, 3, 5]
    assert float(d) == pytest.approx(math.hypot(3 * 2 / 8, 5 * 2 / 16))
    # numpy input and an empty mask (all zeros: no pull)
    assert float(L.mask_distance_transform(np.zeros((1, 4, 4))).abs().max()) == 0.0


def test_flow_dt_loss_known_value_and_gradient():
    mask = torch.zeros(2, 8, 8)
    mask[:, :, :4] = 1
    dt = L.mask_distance_transform(mask)
    inside = torch.tensor([_pixel_centre(1, 8), _pixel_centre(5, 8)])  # (x, y) in the mask
    outside = torch.tensor([_pixel_centre(6, 8), _pixel_centre(2, 8)])  # 3 px right of column 3
    coords = torch.stack((inside, outside)).expand(2, 3, 2, 2).contiguous()  # (B, F, T, 2)
    # mean over B F T: half the texels at 0, half at 3 * 2 / 8
    assert float(L.flow_dt_loss(coords, dt)) == pytest.approx(0.5 * 3 * 2 / 8)
    coords.requires_grad_(True)
    L.flow_dt_loss(coords, dt).backward()
    assert bool(torch.isfinite(coords.grad).all())
    assert bool((coords.grad[:, :, 1, 0] > 0).all())  # moving an outside texel right increases the loss
    assert torch.equal(coords.grad[:, :, 0], torch.zeros(2, 3, 2))  # deep inside: no pull
    with pytest.raises(ValueError, match="distance"):
        L.flow_dt_loss(coords, dt[:1])


# ---------------------------------------------------------------------------------------- camera


def test_camera_loss_known_values():
    ident = torch.tensor([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    assert float(L.camera_loss(ident, ident)) == 0.0
    flipped = ident.clone()
    flipped[:, 3:] *= -1  # -q is the same rotation
    assert float(L.camera_loss(flipped, ident)) == pytest.approx(0.0, abs=1e-7)
    half = math.sqrt(0.5)
    turned = torch.tensor([[1.0, 0.0, 0.0, half, half, 0.0, 0.0]])  # 90 degrees about x: sin^2(45) = 0.5
    assert float(L.camera_loss(turned, ident)) == pytest.approx(0.5)
    assert float(L.camera_loss(turned, ident, margin=0.2)) == pytest.approx(0.3)  # hinge
    assert float(L.camera_loss(turned, ident, margin=0.6)) == pytest.approx(0.0)
    shifted = torch.tensor([[2.0, 0.5, -1.0, 1.0, 0.0, 0.0, 0.0]])  # MSE of (1, 0.5, -1) over 3 entries
    assert float(L.camera_loss(shifted, ident)) == pytest.approx((1 + 0.25 + 1) / 3)
    x = torch.randn(3, 7, requires_grad=True)
    L.camera_loss(x, torch.randn(3, 7)).backward()
    assert _finite_grad(x)
    with pytest.raises(ValueError, match="cam"):
        L.camera_loss(torch.zeros(2, 6), torch.zeros(2, 6))


def test_deform_loss():
    dV = torch.zeros(2, 4, 3)
    dV[0, 0] = torch.tensor([1.0, 2.0, 2.0])  # |.|^2 = 9, mean over 8 vertices
    assert float(L.deform_loss(dV)) == pytest.approx(9 / 8)
    x = torch.randn(2, 4, 3, requires_grad=True)
    L.deform_loss(x).backward()
    assert torch.allclose(x.grad, 2 * x.detach() / 8)


# ------------------------------------------------------------------------------------ perceptual


def _smooth_images(b: int, size: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(b, 3, 8, 8, generator=g)
    return torch.nn.functional.interpolate(coarse, size=(size, size), mode="bilinear", align_corners=False)


@pytest.mark.parametrize("size,method", [(64, "l1+ssim7"), (160, "l1+ssim7"), (161, "l1+msssim")])
def test_ssim_paths(size, method):
    metric = L.make_perceptual("ssim")
    assert isinstance(metric, L.PerceptualLoss)
    a, b = _smooth_images(2, size, 0), _smooth_images(2, size, 1)
    same = metric(a, a)
    assert same.method == method and torch.allclose(same.value, torch.zeros(2), atol=1e-5)
    pred = a.clone().requires_grad_(True)
    d = metric(pred, b)
    assert d.method == method and bool((d.value > 0.05).all())
    d.value.sum().backward()
    assert _finite_grad(pred)


def test_ssim_path_matches_the_library():
    import pytorch_msssim

    a, b = _smooth_images(1, 64, 0), _smooth_images(1, 64, 1)
    want = (a - b).abs().mean() + 1 - pytorch_msssim.ssim(a, b, data_range=1.0, win_size=7)
    assert float(L.SSIMPerceptual()(a, b).value[0]) == pytest.approx(float(want), rel=1e-6)


def test_texture_loss_inside_mask_only_and_records_method():
    image = _smooth_images(2, 64, 0)
    mask = _square_mask(64, 16, 48, b=2)
    render = image.clone()
    render[..., :8, :] = 0.0  # differs outside the mask only
    out = L.texture_loss(render, image, mask, L.make_perceptual("ssim"))
    assert out["metric"] == "l1+ssim7" and float(out["loss"]) == pytest.approx(0.0, abs=1e-5)
    wrong = (1 - image).requires_grad_(True)
    out = L.texture_loss(wrong, image, mask.unsqueeze(1), L.make_perceptual("ssim"))
    assert float(out["loss"].detach()) > 0.1
    out["loss"].backward()
    assert _finite_grad(wrong)
    assert float(wrong.grad[..., :8, :].abs().max()) == 0.0  # outside the mask: no gradient
    big = _smooth_images(1, 176, 0)
    assert L.texture_loss(big, big, torch.ones(1, 176, 176), L.SSIMPerceptual())["metric"] == "l1+msssim"


def _lpips_files(tmp_path, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    alex, lins = {}, {}
    for k, (index, c_in, c_out, kernel, _, _) in enumerate(L.ALEXNET_CONVS):
        alex[f"features.{index}.weight"] = torch.randn(c_out, c_in, kernel, kernel, generator=g) * 0.05
        alex[f"features.{index}.bias"] = torch.zeros(c_out)
        lins[f"lin{k}.model.1.weight"] = torch.rand(1, c_out, 1, 1, generator=g)
    alex["classifier.1.weight"] = torch.zeros(4, 4)  # ignored
    torch.save(alex, tmp_path / "alexnet.pth")
    torch.save(lins, tmp_path / "alex.pth")
    return tmp_path / "alexnet.pth", tmp_path / "alex.pth", alex, lins


def test_lpips_loader_and_distance(tmp_path):
    alex_path, lin_path, alex, lins = _lpips_files(tmp_path)
    metric = L.make_perceptual("lpips-alex", alexnet_path=alex_path, lpips_path=lin_path)
    assert isinstance(metric, L.PerceptualLoss) and metric.name == "lpips-alex"
    assert torch.equal(metric.convs[2].weight, alex["features.6.weight"])
    assert torch.equal(metric.lins[4].weight, lins["lin4.model.1.weight"])
    a, b = _smooth_images(2, 64, 0), _smooth_images(2, 64, 1)
    assert torch.allclose(metric(a, a).value, torch.zeros(2))
    pred = a.clone().requires_grad_(True)
    d = metric(pred, b)
    assert d.method == "lpips-alex" and bool((d.value > 0).all())
    d.value.sum().backward()
    assert _finite_grad(pred)
    assert all(p.grad is None for p in metric.parameters())  # a fixed metric


def test_lpips_loader_errors(tmp_path):
    with pytest.raises(ValueError, match="user-supplied weights"):
        L.make_perceptual("lpips-alex")
    alex_path, lin_path, _, lins = _lpips_files(tmp_path)
    with pytest.raises(FileNotFoundError, match="lpips_path"):
        L.load_lpips_alex(alex_path, tmp_path / "nope.pth")
    del lins["lin3.model.1.weight"]
    torch.save(lins, lin_path)
    with pytest.raises(KeyError, match="lin3.model.1.weight"):
        L.load_lpips_alex(alex_path, lin_path)
    with pytest.raises(ValueError, match="registered"):
        L.make_perceptual("vgg")


# --------------------------------------------------------------------------------------- weights


def test_loss_weights_are_the_papers():
    w = L.LossWeights()
    assert (w.mask, w.texture, w.laplacian, w.keypoint, w.arap) == (3.0, 3.0, 0.0008, 5.0, 10.0)
    assert (w.flow_dt, w.camera) == (0.5, 2.0)
    with pytest.raises(ValueError, match="LossWeights.arap"):
        L.LossWeights(arap=-1.0)


def test_combine_losses_weights_and_logs():
    w = L.LossWeights(texture=0.0, laplacian=0.0, arap=0.0, camera=0.0, deform=0.0)
    mask = torch.tensor(0.5, requires_grad=True)
    terms = {"mask": mask, "keypoint": torch.tensor(0.2), "flow_dt": torch.tensor(1.0), "arap": torch.tensor(9.0)}
    total, log = L.combine_losses(terms, w)
    assert float(total.detach()) == pytest.approx(3.0 * 0.5 + 5.0 * 0.2 + 0.5 * 1.0)  # arap's weight is 0: ignored
    assert log == pytest.approx({"mask": 1.5, "keypoint": 1.0, "flow_dt": 0.5, "total": 3.0})
    assert all(isinstance(v, float) for v in log.values())
    total.backward()
    assert float(mask.grad) == 3.0
    with pytest.raises(ValueError, match="keypoint"):
        L.combine_losses({"mask": mask, "flow_dt": torch.tensor(1.0)}, w)
    with pytest.raises(ValueError, match="unknown"):
        L.combine_losses({**terms, "chamfer": torch.tensor(1.0)}, w)
    with pytest.raises(ValueError, match="scalar"):
        L.combine_losses({**terms, "mask": torch.ones(2)}, w)
