"""The coefficient anchor: its value, its errors, and that a strong anchor holds beta during adaptation."""

import dataclasses

import pytest
import torch

from tests.adapt.synthetic import write_video
from vmr.adapt.adapt import adapt
from vmr.adapt.anchor import coefficient_anchor_loss, temporal_mean
from vmr.adapt.config import AdaptConfig, AdaptWeights
from vmr.data import RealVideo
from vmr.model.model import CategoryModel
from vmr.model.network import ModelConfig
from vmr.model.template import icosphere_template


def three_basis_model() -> CategoryModel:
    """A tiny untrained model with 3 frozen bases (the template scaled along x, y, z), so beta can move."""
    torch.manual_seed(0)
    t = icosphere_template(2)
    bases = torch.stack([t.vertices * torch.tensor(s) for s in ((1.4, 1, 1), (1, 1.4, 1), (1, 1, 1.4))])
    cfg = ModelConfig(num_vertices=t.num_vertices, uv_size=(32, 64), num_bases=3)
    return CategoryModel(cfg, t, texels_per_side=2, bases=bases).eval()


def test_value_is_the_batch_mean_of_the_squared_distance_and_beta0_gets_no_gradient():
    beta = torch.tensor([[0.5, 0.5], [1.0, 0.0]], requires_grad=True)
    beta0 = torch.tensor([[0.25, 0.75], [1.0, 0.0]], requires_grad=True)
    loss = coefficient_anchor_loss(beta, beta0)
    assert loss.item() == pytest.approx((0.25**2 + 0.25**2 + 0.0) / 2)
    loss.backward()
    assert beta.grad is not None and beta0.grad is None
    assert float(coefficient_anchor_loss(beta0.detach(), beta0)) == 0.0


def test_temporal_mean_averages_a_centred_run_and_repeats_the_ends():
    beta = torch.tensor([[0.0], [3.0], [6.0], [9.0]])
    assert torch.equal(temporal_mean(beta, 0), beta)
    # out[n] = mean of beta[clamp(n - 1 .. n + 1)]
    assert torch.allclose(temporal_mean(beta, 1), torch.tensor([[1.0], [3.0], [6.0], [8.0]]))
    with pytest.raises(ValueError, match="radius"):
        temporal_mean(beta, -1)
    with pytest.raises(ValueError, match="expected"):
        temporal_mean(torch.zeros(4), 1)


def test_shapes_must_match():
    with pytest.raises(ValueError, match="expected the same"):
        coefficient_anchor_loss(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="expected the same"):
        coefficient_anchor_loss(torch.zeros(3), torch.zeros(3))


def test_the_anchor_keeps_beta_nearer_the_untuned_prediction(tmp_path):
    frames, masks, _ = write_video(tmp_path / "video", 4)
    video = RealVideo(frames, masks, size=64)
    base = AdaptConfig(window_size=4, stride=2, iterations=6, batch_size=2, renderer="torch", camera_hypotheses=1,
                       lr=1e-4, weights=AdaptWeights(texture=0, texture_invariance=0, part=0))
    drift = {}
    for weight in (0.0, 100.0):
        cfg = dataclasses.replace(base, weights=dataclasses.replace(base.weights, coefficient_anchor=weight))
        torch.manual_seed(0)
        res = adapt(three_basis_model(), video, cfg, tmp_path / f"w{weight}", progress=False, write=False)
        assert ("coefficient_anchor" in res.log[0]) == (weight > 0)
        drift[weight] = float((res.after.beta - res.before.beta).abs().mean())
    assert drift[0.0] > 0  # tuning moves the coefficients
    # Adam's steps are about lr whatever the weight, so the anchor damps the drift rather than stopping it
    assert drift[100.0] < 0.75 * drift[0.0]
