"""Reconstruction network: output shapes, norms, heads at initialisation, stages, compose_shape."""

import pytest
import torch
from torch import nn

from vmr.model.network import ModelConfig, Prediction, ReconstructionNet, StageFlags, compose_shape
from vmr.model.template import find_symmetry

V = 50  # a small vertex count keeps the dV head cheap
UV = (32, 64)


def _net(**kw) -> ReconstructionNet:
    torch.manual_seed(0)
    return ReconstructionNet(ModelConfig(num_vertices=V, uv_size=UV, num_bases=3, **kw))


@pytest.fixture(scope="module")
def default_net() -> ReconstructionNet:
    """One ResNet-18-GN network shared by the tests that only run it (building and running cost CPU)."""
    return _net()


def _check_prediction(p: Prediction, b: int) -> None:
    assert p.beta.shape == (b, 3) and p.dV.shape == (b, V, 3) and p.cam.shape == (b, 7)
    assert p.flow.shape == (b, 2, *UV) and p.feature.shape == (b, 200)
    assert torch.allclose(p.beta.sum(-1), torch.ones(b))
    assert bool((p.cam[:, 0] > 0).all())
    assert torch.allclose(p.cam[:, 3:].norm(dim=-1), torch.ones(b), atol=1e-6)
    assert float(p.flow.abs().max().detach()) < 1
    # near zero at initialisation: the default Linear init would give offsets of order 0.1-1
    assert 0 < float(p.dV.abs().max()) < 0.02


@pytest.mark.parametrize(
    "encoder,norm,size",
    [("resnet18", "group", 64), ("resnet18", "group", 128), ("resnet18", "batch", 64), ("resnet18", "batch", 128),
     ("resnet50", "group", 64), ("resnet50", "batch", 64)],
)  # fmt: skip
def test_output_shapes_and_heads(encoder, norm, size):
    net = _net(encoder=encoder, norm=norm)
    with torch.no_grad():
        p = net(torch.rand(2, 3, size, size))
    _check_prediction(p, 2)
    batchnorms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if norm == "group":
        assert not batchnorms
    else:  # ACMR: BatchNorm also in the neck conv and both fully connected layers
        assert any(isinstance(m, nn.BatchNorm1d) for m in net.encoder.fc.modules())
        assert any(isinstance(m, nn.BatchNorm2d) for m in net.encoder.neck.modules())


def test_stem_without_max_pool_doubles_the_feature_map_and_keeps_the_keys():
    pooled, unpooled = _net(), _net(stem_pool=False)
    x = torch.rand(2, 3, 64, 64)
    assert pooled.encoder.resnet.features(x).shape == (2, 512, 2, 2)
    assert unpooled.encoder.resnet.features(x).shape == (2, 512, 4, 4)
    assert pooled.state_dict().keys() == unpooled.state_dict().keys()
    unpooled.load_state_dict(pooled.state_dict())  # same parameters, a different function of the image
    with torch.no_grad():
        a, b = pooled(x), unpooled(x)
    _check_prediction(b, 2)
    assert not torch.allclose(a.feature, b.feature)


def test_group_model_fc_has_no_norm_and_backward_reaches_every_head(default_net):
    net = default_net
    assert all(isinstance(m, (nn.Sequential, nn.Linear, nn.LeakyReLU)) for m in net.encoder.fc.modules())
    p = net(torch.rand(2, 3, 32, 32))  # the smallest input: one layer4 cell, pooled up to P x P
    (p.beta[:, 0].sum() + p.dV.sum() + p.flow.mean() + p.cam.sum()).backward()
    for name, module in net.parts().items():
        grads = [q.grad for q in module.parameters()]
        assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads), name


def test_camera_initial_bias():
    net = _net(init_scale=0.7, init_quaternion=(0.0, 0.0, 1.0, 0.0))
    cam = net.camera(torch.zeros(1, 200))  # a zero feature shows the biases alone
    assert torch.allclose(cam, torch.tensor([[0.7, 0, 0, 0, 0, 1, 0]]), atol=1e-6)
    # scale = relu(x + 1) + 1e-12 stays positive even when the linear output is very negative
    with torch.no_grad():
        net.camera.scale.bias.fill_(-50.0)
    assert float(net.camera(torch.zeros(1, 200))[0, 0].detach()) == pytest.approx(1e-12)


def test_stage_flags_freeze_heads_and_zero_dv(default_net):
    net = default_net
    net.set_stage(StageFlags(use_deform=False, train_basis=False))
    with torch.no_grad():
        p = net(torch.rand(2, 3, 64, 64))
    assert torch.equal(p.dV, torch.zeros(2, V, 3))
    assert not any(q.requires_grad for q in net.deform.parameters())
    assert not any(q.requires_grad for q in net.basis.parameters())
    assert all(q.requires_grad for q in net.texture.parameters())
    net.set_stage(StageFlags())
    assert all(q.requires_grad for q in net.parameters())
    with torch.no_grad():
        assert float(net(torch.rand(2, 3, 64, 64)).dV.abs().max()) > 0


def test_symmetric_dv_mirrors_offsets():
    # 5 vertices: pairs (0, 3) and (1, 4) across x = 0, vertex 2 on the plane
    verts = torch.tensor([[0.5, 0.1, 0.2], [0.3, -0.4, 0.1], [0.0, 0.7, 0.3], [-0.5, 0.1, 0.2], [-0.3, -0.4, 0.1]])
    sym = find_symmetry(verts)
    torch.manual_seed(0)
    net = ReconstructionNet(ModelConfig(num_vertices=5, uv_size=UV, symmetric_dv=True), symmetry=sym)
    assert net.deform.linear.out_features == 3 * 3  # vertices 0, 1, 2 are predicted
    with torch.no_grad():
        net.deform.linear.weight.normal_()
        dv = net(torch.rand(2, 3, 64, 64)).dV
    flip = torch.tensor([-1.0, 1.0, 1.0])
    assert torch.equal(dv[:, 3], dv[:, 0] * flip) and torch.equal(dv[:, 4], dv[:, 1] * flip)
    assert torch.equal(dv[:, 2, 0], torch.zeros(2)) and bool((dv[:, 2, 1:] != 0).all())
    assert bool((dv[:, 0] != 0).all())
    with pytest.raises(ValueError, match="symmetry"):
        ReconstructionNet(ModelConfig(num_vertices=5, uv_size=UV, symmetric_dv=True))
    with pytest.raises(ValueError, match="num_vertices"):
        ReconstructionNet(ModelConfig(num_vertices=6, uv_size=UV, symmetric_dv=True), symmetry=sym)


def test_load_encoder_weights(default_net):
    from vmr.model import resnet

    source = resnet.ResNet("resnet18", resnet.group_norm(), num_classes=1000)
    report = default_net.load_encoder_weights(source.state_dict())
    assert dict(report.skipped).keys() == {"fc.weight", "fc.bias"} and not report.missing
    assert torch.equal(default_net.encoder.resnet.layer1[0].conv1.weight, source.layer1[0].conv1.weight)


def test_compose_shape():
    bases = torch.randn(3, 4, 3)
    beta = torch.tensor([[1.0, 0.0, 0.0], [0.25, 0.25, 0.5]])
    dV = torch.randn(2, 4, 3)
    verts = compose_shape(bases, beta, dV)
    assert torch.allclose(verts[0], bases[0] + dV[0])
    assert torch.allclose(verts[1], 0.25 * bases[0] + 0.25 * bases[1] + 0.5 * bases[2] + dV[1])
    with pytest.raises(ValueError, match="beta"):
        compose_shape(bases, beta[:, :2], dV)
    with pytest.raises(ValueError, match="dV"):
        compose_shape(bases, beta, dV[:, :3])


@pytest.mark.parametrize(
    "field,value",
    [("encoder", "resnet34"), ("norm", "instance"), ("uv_size", (48, 64)), ("pool_size", 3), ("num_bases", 0), ("gn_groups", 24),
     ("uv_size", 64), ("init_scale", 0.0), ("init_quaternion", (0, 0, 0, 0)), ("init_quaternion", (1, 0, 0)),
     ("stem_pool", 0), ("symmetric_dv", "yes")],
)  # fmt: skip
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=f"ModelConfig.{field}"):
        ModelConfig(**{field: value})


def test_bad_images_raise(default_net):
    net = default_net
    with pytest.raises(ValueError, match="images"):
        net(torch.rand(2, 1, 64, 64))
    with pytest.raises(ValueError, match="images"):
        net(torch.rand(2, 3, 16, 16))
