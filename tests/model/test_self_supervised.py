"""The self-supervised setting (UMR's stage 1, ``supervision="self"``): no keypoints or SfM used, the
texture-cycle loss, the template swapped for the mean prediction without changing any prediction,
and a run that trains, resumes exactly and refuses what the setting does not have."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from tests.model.test_train import tiny_collection, tiny_config  # noqa: F401 (a fixture)
from vmr.model import train as T
from vmr.model.losses import LossWeights, texture_cycle_loss


def test_texture_cycle_loss_is_the_mean_squared_gap_over_visible_texels():
    g = torch.Generator().manual_seed(0)
    flow = torch.rand(2, 5, 4, 2, generator=g, dtype=torch.float64, requires_grad=True)
    proj = torch.rand(2, 5, 4, 2, generator=g, dtype=torch.float64, requires_grad=True)
    vis = torch.rand(2, 5, 4, generator=g) < 0.5
    loss = texture_cycle_loss(flow, proj, vis)
    want = ((flow - proj).square().sum(-1)[vis]).mean()
    torch.testing.assert_close(loss, want)
    assert float(texture_cycle_loss(proj, proj, vis).detach()) == 0.0
    assert float(texture_cycle_loss(flow, proj, torch.zeros_like(vis)).detach()) == 0.0  # nothing visible: 0, not NaN
    assert torch.autograd.gradcheck(lambda a, b: texture_cycle_loss(a, b, vis), (flow, proj))
    with pytest.raises(ValueError, match="visible"):
        texture_cycle_loss(flow, proj, vis.float())


def test_texture_cycle_term_is_zero_where_the_flow_points_at_the_projection(tiny_collection):  # noqa: F811
    """The objective's term projects the texel centres with the predicted camera into the flow's grid
    units: a flow that samples exactly there scores 0 (up to rounding), a shifted one does not."""
    import renderers.sampling
    from vmr.model.images import load_images
    from vmr.model.objective import Objective, ObjectiveConfig

    images = load_images(tiny_collection, "train", progress=False)
    start = T.mask_start(images, T.icosphere_template(1))
    model = T.new_stage1_model(tiny_config(tiny_collection, supervision="self"), start)
    objective = Objective(ObjectiveConfig(renderer="torch"), model, images.size)
    batch = images.batch(torch.arange(4))
    rec = model(batch["image"])
    vis = objective.texel_visibility(model, rec)
    assert vis.any()
    exact = renderers.sampling.ndc_to_grid(objective.projected_texels(model, rec), images.size)
    w = LossWeights(texture_cycle=1.0, mask=0, texture=0, laplacian=0, keypoint=0, arap=0, flow_dt=0, camera=0,
                    deform=0)  # fmt: skip
    terms, _ = objective.terms(model, dataclasses.replace(rec, texels=exact), batch, w)
    assert float(terms["texture_cycle"].detach()) < 1e-10
    terms, _ = objective.terms(model, dataclasses.replace(rec, texels=exact + 0.1), batch, w)
    torch.testing.assert_close(terms["texture_cycle"], torch.tensor(0.02), atol=1e-6, rtol=1e-5)


def test_mean_template_swap_keeps_every_prediction(tiny_collection):  # noqa: F811
    from vmr.model.images import load_images

    images = load_images(tiny_collection, "train", progress=False)
    model = T.new_stage1_model(
        tiny_config(tiny_collection, supervision="self"), T.mask_start(images, T.icosphere_template(1))
    )
    with torch.no_grad():  # a deformation with a clear mean, as after some training
        model.net.deform.linear.bias.normal_(0, 0.05, generator=torch.Generator().manual_seed(1))
    model.eval()
    x = images.batch(torch.arange(len(images)))["image"]
    before = model(x).verts
    template = model.bases().clone()
    moved = T.replace_template_by_mean(model, images, "cpu", limit=len(images), seed=0)
    after = model(x)
    assert moved > 0.01
    torch.testing.assert_close(after.verts, before, atol=1e-5, rtol=0)
    assert float(after.prediction.dV.detach().mean(0).abs().max()) < 1e-5  # the mean deformation is now 0
    torch.testing.assert_close(model.bases()[0], before.mean(0), atol=1e-5, rtol=0)  # the template is the mean shape
    assert not torch.allclose(model.bases(), template)
    centre = model.current_symmetry().centre
    assert float(model.bases().detach()[0, centre, 0].abs().max()) == 0.0  # the centre plane stays at x = 0


def test_self_supervised_run_uses_no_keypoints_and_resumes_exactly(tiny_collection, tmp_path, monkeypatch):  # noqa: F811
    from vmr.model.io import load_model

    def no_sfm(*a, **k):
        raise AssertionError("the self-supervised setting must not run SfM")

    monkeypatch.setattr(T, "sfm_start", no_sfm)
    # 16 training images, batch 4: an epoch is 4 steps; updates at epochs 1 and 2 (steps 4 and 8)
    cfg = tiny_config(tiny_collection, supervision="self", stage1_steps=10, template_update_epochs=1)
    seen = []
    full = T.train(cfg, tmp_path / "full", progress=False, callback=lambda st, s, logged: seen.append(logged))
    assert set(full["stages"]) == {"stage1"}

    def no_constants(name):
        raise AssertionError(f"summary.json is not strict JSON: {name}")

    written = json.loads((tmp_path / "full" / "summary.json").read_text(), parse_constant=no_constants)
    assert written["stages"]["stage1"]["pck"] is None  # no keypoints on the model: undefined, not NaN
    assert all("keypoint" not in l and "camera" not in l and "arap" not in l for l in seen)
    assert all("texture_cycle" in l for l in seen)
    log = (tmp_path / "full" / "log.csv").read_text()
    assert log.count("template_update_max_move") == 2
    ref = load_model(tmp_path / "full" / "stage1.model.pt")
    assert ref.keypoint_source == "none"
    first = T.new_stage1_model(cfg, T.mask_start(T.load_images(tiny_collection, "train", progress=False),
                                                 T.icosphere_template(1)))  # fmt: skip
    assert not torch.allclose(ref.bases(), first.bases())  # the template moved

    stops = {3, 6}

    def interrupt(stage, step, logged):
        if step in stops:
            stops.discard(step)
            raise KeyboardInterrupt

    out = tmp_path / "resumed"
    for _ in range(2):
        with pytest.raises(T.TrainingInterrupted):
            T.train(cfg, out, progress=False, resume=True, callback=interrupt)
    T.train(cfg, out, progress=False, resume=True)
    got = load_model(out / "stage1.model.pt")
    for k, v in ref.state_dict().items():
        assert torch.equal(v, got.state_dict()[k]), k


def test_self_supervised_setting_refuses_what_it_does_not_have(tiny_collection, tmp_path):  # noqa: F811
    cfg = tiny_config(tiny_collection, supervision="self")
    with pytest.raises(ValueError, match="stage 1 alone"):
        T.train(cfg, tmp_path / "a", stages=("stage1", "stage2"), progress=False)
    with pytest.raises(ValueError, match="no keypoint, ARAP or camera"):
        tiny_config(tiny_collection, supervision="self", self_weights=LossWeights(keypoint=5.0, arap=0, camera=0))
    with pytest.raises(ValueError, match="supervision"):
        tiny_config(tiny_collection, supervision="none")
    with pytest.raises(ValueError, match="template_update_epochs"):
        tiny_config(tiny_collection, template_update_epochs=-1)
