"""ResNet encoders: torchvision's state-dict names and shapes, GroupNorm, loading torchvision weights."""

import pytest
import torch
from torch import nn

from vmr.model import resnet

# torchvision's resnet18 modules, written out by hand: (name, kind, shape). "bn" entries expand to
# weight, bias, running_mean, running_var (C,) and num_batches_tracked (), as in torchvision.
RESNET18_MODULES = """
conv1 conv 64 3 7 7
bn1 bn 64
layer1.0.conv1 conv 64 64 3 3
layer1.0.bn1 bn 64
layer1.0.conv2 conv 64 64 3 3
layer1.0.bn2 bn 64
layer1.1.conv1 conv 64 64 3 3
layer1.1.bn1 bn 64
layer1.1.conv2 conv 64 64 3 3
layer1.1.bn2 bn 64
layer2.0.conv1 conv 128 64 3 3
layer2.0.bn1 bn 128
layer2.0.conv2 conv 128 128 3 3
layer2.0.bn2 bn 128
layer2.0.downsample.0 conv 128 64 1 1
layer2.0.downsample.1 bn 128
layer2.1.conv1 conv 128 128 3 3
layer2.1.bn1 bn 128
layer2.1.conv2 conv 128 128 3 3
layer2.1.bn2 bn 128
layer3.0.conv1 conv 256 128 3 3
layer3.0.bn1 bn 256
layer3.0.conv2 conv 256 256 3 3
layer3.0.bn2 bn 256
layer3.0.downsample.0 conv 256 128 1 1
layer3.0.downsample.1 bn 256
layer3.1.conv1 conv 256 256 3 3
layer3.1.bn1 bn 256
layer3.1.conv2 conv 256 256 3 3
layer3.1.bn2 bn 256
layer4.0.conv1 conv 512 256 3 3
layer4.0.bn1 bn 512
layer4.0.conv2 conv 512 512 3 3
layer4.0.bn2 bn 512
layer4.0.downsample.0 conv 512 256 1 1
layer4.0.downsample.1 bn 512
layer4.1.conv1 conv 512 512 3 3
layer4.1.bn1 bn 512
layer4.1.conv2 conv 512 512 3 3
layer4.1.bn2 bn 512
fc linear 1000 512
"""

# resnet50: the first block of each stage in full (with its projection) and the shape every later
# block of that stage repeats; stage widths 64/128/256/512, outputs 256/512/1024/2048, stride on conv2.
RESNET50_FIRST_BLOCKS = """
layer1.0.conv1 conv 64 64 1 1
layer1.0.conv2 conv 64 64 3 3
layer1.0.conv3 conv 256 64 1 1
layer1.0.downsample.0 conv 256 64 1 1
layer2.0.conv1 conv 128 256 1 1
layer2.0.conv2 conv 128 128 3 3
layer2.0.conv3 conv 512 128 1 1
layer2.0.downsample.0 conv 512 256 1 1
layer3.0.conv1 conv 256 512 1 1
layer3.0.conv2 conv 256 256 3 3
layer3.0.conv3 conv 1024 256 1 1
layer3.0.downsample.0 conv 1024 512 1 1
layer4.0.conv1 conv 512 1024 1 1
layer4.0.conv2 conv 512 512 3 3
layer4.0.conv3 conv 2048 512 1 1
layer4.0.downsample.0 conv 2048 1024 1 1
"""
RESNET50_LATER_BLOCK = {  # stage -> (conv1, conv2, conv3) shapes of blocks 1.. of that stage
    1: ((64, 256, 1, 1), (64, 64, 3, 3), (256, 64, 1, 1)),
    2: ((128, 512, 1, 1), (128, 128, 3, 3), (512, 128, 1, 1)),
    3: ((256, 1024, 1, 1), (256, 256, 3, 3), (1024, 256, 1, 1)),
    4: ((512, 2048, 1, 1), (512, 512, 3, 3), (2048, 512, 1, 1)),
}
RESNET50_DEPTHS = {1: 3, 2: 4, 3: 6, 4: 3}


def _expand(modules: str) -> dict[str, tuple]:
    keys = {}
    for line in modules.strip().splitlines():
        name, kind, *dims = line.split()
        shape = tuple(int(d) for d in dims)
        if kind == "bn":
            for stat in ("weight", "bias", "running_mean", "running_var"):
                keys[f"{name}.{stat}"] = shape
            keys[f"{name}.num_batches_tracked"] = ()
        elif kind == "conv":
            keys[f"{name}.weight"] = shape
        else:
            keys[f"{name}.weight"] = shape
            keys[f"{name}.bias"] = shape[:1]
    return keys


def _bn_of(conv_name: str, out_channels: int) -> str:
    # the norm that follows a conv: convN -> bnN, downsample.0 -> downsample.1
    if conv_name.endswith("downsample.0"):
        return f"{conv_name[:-1]}1 bn {out_channels}"
    return f"{conv_name.replace('conv', 'bn')} bn {out_channels}"


def _resnet50_expected() -> dict[str, tuple]:
    lines = ["conv1 conv 64 3 7 7", "bn1 bn 64"]
    for line in RESNET50_FIRST_BLOCKS.strip().splitlines():
        name, _, c_out, *_ = line.split()
        lines += [line, _bn_of(name, int(c_out))]
    for stage, shapes in RESNET50_LATER_BLOCK.items():
        for block in range(1, RESNET50_DEPTHS[stage]):
            for n, shape in enumerate(shapes, start=1):
                name = f"layer{stage}.{block}.conv{n}"
                lines += [f"{name} conv {' '.join(map(str, shape))}", _bn_of(name, shape[0])]
    lines.append("fc linear 1000 2048")
    return _expand("\n".join(lines))


def _shapes(model: nn.Module) -> dict[str, tuple]:
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def test_resnet18_keys_and_shapes_match_torchvision():
    expected = _expand(RESNET18_MODULES)
    assert len(expected) == 122  # 20 convs + 1 fc (2) + 20 norms x 5 entries
    assert _shapes(resnet.resnet18()) == expected
    # parameter count of torchvision's resnet18 (published: 11,689,512)
    assert sum(p.numel() for p in resnet.resnet18().parameters()) == 11_689_512


def test_resnet50_keys_and_shapes_match_torchvision():
    expected = _resnet50_expected()
    assert len(expected) == 320  # 53 convs + fc (2) + 53 norms x 5 entries
    model = resnet.resnet50()
    assert _shapes(model) == expected
    assert sum(p.numel() for p in model.parameters()) == 25_557_032  # torchvision's resnet50
    assert list(model.state_dict())[:2] == ["conv1.weight", "bn1.weight"]


@pytest.mark.parametrize("arch,channels", [("resnet18", 512), ("resnet50", 2048)])
def test_group_norm_model_has_no_batchnorm_and_features_shape(arch, channels):
    model = resnet.ResNet(arch, norm_layer=resnet.group_norm(32), num_classes=None)
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())
    assert sum(isinstance(m, nn.GroupNorm) for m in model.modules()) == (20 if arch == "resnet18" else 53)
    assert "fc.weight" not in model.state_dict()
    f = model(torch.rand(1, 3, 64, 96))
    assert f.shape == (1, channels, 2, 3)
    assert model.out_channels == channels


def test_load_torchvision_weights_into_batchnorm_and_groupnorm(tmp_path):
    torch.manual_seed(0)
    source = resnet.resnet18()
    with torch.no_grad():
        for v in source.state_dict().values():
            if v.is_floating_point():
                v.uniform_(0.5, 1.5)
    path = tmp_path / "resnet18.pth"
    torch.save(source.state_dict(), path)

    bn_model = resnet.resnet18()
    report = resnet.load_torchvision_weights(bn_model, path)
    assert len(report.loaded) == 122 and not report.skipped and not report.missing
    for k, v in bn_model.state_dict().items():
        assert torch.equal(v, source.state_dict()[k]), k

    gn_model = resnet.ResNet("resnet18", resnet.group_norm(), num_classes=None)
    report = resnet.load_torchvision_weights(gn_model, path)
    skipped = dict(report.skipped)
    # 20 norms x 3 statistics have no place in a GroupNorm; fc is absent from a headless encoder
    assert len(skipped) == 62
    assert skipped["layer4.1.bn2.running_var"].startswith("BatchNorm statistic")
    assert skipped["fc.weight"] == "no such key in the model"
    assert not report.missing and len(report.loaded) == 122 - 62
    assert torch.equal(gn_model.layer3[0].bn1.weight, source.layer3[0].bn1.weight)
    assert torch.equal(gn_model.layer2[0].downsample[0].weight, source.layer2[0].downsample[0].weight)
    assert "skipped fc.weight" in str(report)


def test_load_reports_shape_mismatch_and_bad_inputs(tmp_path):
    state = resnet.resnet18(num_classes=10).state_dict()
    model = resnet.resnet18()
    report = resnet.load_torchvision_weights(model, {"module." + k: v for k, v in state.items()})
    assert dict(report.skipped)["fc.weight"] == "shape (10, 512) in file, (1000, 512) in model"
    assert report.missing == ["fc.weight", "fc.bias"]
    with pytest.raises(ValueError, match="fc.weight"):
        resnet.load_torchvision_weights(model, state, strict_shapes=True)
    with pytest.raises(FileNotFoundError, match="no file"):
        resnet.load_torchvision_weights(model, tmp_path / "missing.pth")
    with pytest.raises(TypeError, match="model"):
        resnet.load_torchvision_weights(nn.Linear(2, 2), state)
    with pytest.raises(ValueError, match="arch"):
        resnet.ResNet("resnet34")
    with pytest.raises(ValueError, match="groups"):
        resnet.ResNet("resnet18", resnet.group_norm(7))
