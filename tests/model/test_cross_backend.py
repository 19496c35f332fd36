"""The model runs unchanged on every backend: same losses and gradients within float32 tolerance, and the
same parameters after a few plain SGD steps (Adam would amplify float32 noise on near-zero gradients)."""

from __future__ import annotations

import pytest
import torch

import renderers
from vmr.model.losses import LossWeights, combine_losses
from vmr.model.model import CategoryModel
from vmr.model.network import ModelConfig
from vmr.model.objective import Objective, ObjectiveConfig
from vmr.model.template import icosphere_template

BACKENDS = [n for n, s in renderers.available().items() if s == "available"]
SIZE = 48


def _model() -> CategoryModel:
    torch.manual_seed(0)
    t = icosphere_template(2)
    cfg = ModelConfig(num_vertices=t.num_vertices, uv_size=(32, 32), symmetric_dv=True, init_scale=0.7)
    return CategoryModel(cfg, t, texels_per_side=2)


def _batch():
    g = torch.Generator().manual_seed(1)
    image = torch.rand(2, 3, SIZE, SIZE, generator=g)
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, SIZE), torch.linspace(-1, 1, SIZE), indexing="ij")
    mask = ((xx / 0.7) ** 2 + (yy / 0.45) ** 2 < 1).float().expand(2, SIZE, SIZE).contiguous()
    kp = torch.zeros(2, 3, 3)
    kp[..., :2] = torch.rand(2, 3, 2, generator=g) - 0.5
    kp[..., 2] = 1.0
    return {"image": image, "mask": mask, "keypoints": kp, "has_keypoints": torch.ones(2, dtype=torch.bool)}


def _terms_and_grads(backend: str, model: CategoryModel, batch: dict):
    objective = Objective(ObjectiveConfig(renderer=backend), model, SIZE)
    weights = LossWeights(camera=0.0, arap=0.0)
    model.zero_grad(set_to_none=True)
    rec = model(batch["image"])
    terms, _ = objective.terms(model, rec, batch, weights)
    total, logged = combine_losses(terms, weights)
    total.backward()
    grads = {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}
    return logged, grads


@pytest.fixture(scope="module")
def reference():
    model = _model()
    model.set_keypoint_vertices(torch.tensor([0, 5, 11]))
    return model, _batch()


@pytest.mark.skipif(len(BACKENDS) < 2, reason=f"needs two renderer backends; available: {BACKENDS}")
@pytest.mark.parametrize("backend", [b for b in BACKENDS if b != "torch"])
def test_losses_and_gradients_agree_with_torch(reference, backend):
    model, batch = reference
    want_log, want = _terms_and_grads("torch", model, batch)
    got_log, got = _terms_and_grads(backend, model, batch)
    assert want_log.keys() == got_log.keys()
    for k in want_log:
        assert got_log[k] == pytest.approx(want_log[k], rel=1e-4, abs=1e-6), k
    assert want.keys() == got.keys()
    for name in want:
        scale = float(want[name].abs().max())
        torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-5 * scale + 1e-9, msg=name)


@pytest.mark.skipif(len(BACKENDS) < 2, reason=f"needs two renderer backends; available: {BACKENDS}")
@pytest.mark.parametrize("backend", [b for b in BACKENDS if b != "torch"])
def test_sgd_steps_reach_the_same_parameters(backend):
    batch = _batch()
    finals = {}
    for name in ("torch", backend):
        model = _model()
        model.set_keypoint_vertices(torch.tensor([0, 5, 11]))
        start = {k: v.detach().clone() for k, v in model.state_dict().items()}
        opt = torch.optim.SGD(model.parameters(), lr=0.05)
        for _ in range(3):
            _terms_and_grads(name, model, batch)
            opt.step()
        finals[name] = {k: v.detach().clone() for k, v in model.state_dict().items()}
    moved = max(float((finals["torch"][k] - start[k]).abs().max()) for k in start if start[k].is_floating_point()
                and start[k].numel())  # fmt: skip
    assert moved > 1e-4
    for k, a in finals["torch"].items():
        if a.is_floating_point() and a.numel():
            assert float((a - finals[backend][k]).abs().max()) < 1e-3 * moved + 1e-7, k
