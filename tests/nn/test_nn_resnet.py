"""ResNet encoder: torchvision's resnet18 names and shapes, weight loading, feature shapes."""

from __future__ import annotations

import math

import pytest
import torch

from ltmvo.errors import ShapeError
from ltmvo.nn.resnet import ResNetEncoder, fold_batchnorm, load_torchvision_weights
from ltmvo.nn.weights import WeightsError

# torchvision.models.resnet18(): every conv (bias=False) and the channels of every BatchNorm,
# written out from the architecture (BasicBlock x [2, 2, 2, 2]).
RESNET18_CONVS = {
    "conv1.weight": [64, 3, 7, 7],
    "layer1.0.conv1.weight": [64, 64, 3, 3],
    "layer1.0.conv2.weight": [64, 64, 3, 3],
    "layer1.1.conv1.weight": [64, 64, 3, 3],
    "layer1.1.conv2.weight": [64, 64, 3, 3],
    "layer2.0.conv1.weight": [128, 64, 3, 3],
    "layer2.0.conv2.weight": [128, 128, 3, 3],
    "layer2.0.downsample.0.weight": [128, 64, 1, 1],
    "layer2.1.conv1.weight": [128, 128, 3, 3],
    "layer2.1.conv2.weight": [128, 128, 3, 3],
    "layer3.0.conv1.weight": [256, 128, 3, 3],
    "layer3.0.conv2.weight": [256, 256, 3, 3],
    "layer3.0.downsample.0.weight": [256, 128, 1, 1],
    "layer3.1.conv1.weight": [256, 256, 3, 3],
    "layer3.1.conv2.weight": [256, 256, 3, 3],
    "layer4.0.conv1.weight": [512, 256, 3, 3],
    "layer4.0.conv2.weight": [512, 512, 3, 3],
    "layer4.0.downsample.0.weight": [512, 256, 1, 1],
    "layer4.1.conv1.weight": [512, 512, 3, 3],
    "layer4.1.conv2.weight": [512, 512, 3, 3],
}
RESNET18_BNS = {
    "bn1": 64,
    "layer1.0.bn1": 64,
    "layer1.0.bn2": 64,
    "layer1.1.bn1": 64,
    "layer1.1.bn2": 64,
    "layer2.0.bn1": 128,
    "layer2.0.bn2": 128,
    "layer2.0.downsample.1": 128,
    "layer2.1.bn1": 128,
    "layer2.1.bn2": 128,
    "layer3.0.bn1": 256,
    "layer3.0.bn2": 256,
    "layer3.0.downsample.1": 256,
    "layer3.1.bn1": 256,
    "layer3.1.bn2": 256,
    "layer4.0.bn1": 512,
    "layer4.0.bn2": 512,
    "layer4.0.downsample.1": 512,
    "layer4.1.bn1": 512,
    "layer4.1.bn2": 512,
}
RESNET18_FC = {"fc.weight": [1000, 512], "fc.bias": [1000]}


def resnet18_shapes(with_tracked: bool = True) -> dict[str, list[int]]:
    shapes = dict(RESNET18_CONVS)
    for name, c in RESNET18_BNS.items():
        for entry in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{name}.{entry}"] = [c]
        if with_tracked:
            shapes[f"{name}.num_batches_tracked"] = []
    return shapes


def torchvision_file(path, *, with_tracked: bool = True, seed: int = 0) -> dict[str, torch.Tensor]:
    """A file laid out like torchvision's resnet18 weights (random values), written to ``path``."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for name, shape in {**resnet18_shapes(with_tracked), **RESNET18_FC}.items():
        if name.endswith("num_batches_tracked"):
            state[name] = torch.tensor(5)
        elif name.endswith("running_var"):
            state[name] = torch.rand(shape, generator=g) + 0.5
        else:
            state[name] = torch.randn(shape, generator=g) * 0.05
    torch.save(state, path)
    return state


def test_names_and_shapes_are_torchvision_resnet18():
    got = {k: list(v.shape) for k, v in ResNetEncoder(18).state_dict().items()}
    assert got == resnet18_shapes()
    assert len(got) == 122 - 2  # torchvision's 122 entries without fc


def test_resnet34_block_layout():
    names = ResNetEncoder(34, width=0.0625).state_dict()
    blocks = {k.split(".")[0]: int(k.split(".")[1]) + 1 for k in names if k.startswith("layer")}
    assert blocks == {"layer1": 3, "layer2": 4, "layer3": 6, "layer4": 3}


def test_load_torchvision_file_strictly(tmp_path):
    path = tmp_path / "resnet18.pth"
    state = torchvision_file(path)
    encoder = ResNetEncoder(18)
    load_torchvision_weights(encoder, path)
    loaded = encoder.state_dict()
    for name in resnet18_shapes():
        assert torch.equal(loaded[name], state[name]), name


def test_old_file_without_num_batches_tracked_loads(tmp_path):
    path = tmp_path / "resnet18-5c106cde.pth"
    state = torchvision_file(path, with_tracked=False)
    encoder = ResNetEncoder(18)
    load_torchvision_weights(encoder, path)
    assert torch.equal(encoder.layer4[1].bn2.running_var, state["layer4.1.bn2.running_var"])


def test_multi_image_conv1_is_tiled_and_divided(tmp_path):
    path = tmp_path / "resnet18.pth"
    state = torchvision_file(path)
    single, pair = ResNetEncoder(18), ResNetEncoder(18, num_input_images=2)
    load_torchvision_weights(single, path)
    load_torchvision_weights(pair, path)
    w = state["conv1.weight"]
    assert torch.equal(pair.conv1.weight, torch.cat([w, w], dim=1) / 2)
    # so two copies of a frame give the single-frame features
    single.eval(), pair.eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        for a, b in zip(single(x), pair(torch.cat([x, x], dim=1)), strict=True):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_missing_unexpected_and_misshaped_keys_are_named(tmp_path):
    path = tmp_path / "resnet18.pth"
    state = torchvision_file(path)
    del state["layer3.1.conv2.weight"]
    state["layer5.0.conv1.weight"] = torch.zeros(1)
    torch.save(state, path)
    with pytest.raises(WeightsError) as info:
        load_torchvision_weights(ResNetEncoder(18), path)
    text = str(info.value)
    assert "layer3.1.conv2.weight" in text and "layer5.0.conv1.weight" in text and str(path) in text

    torchvision_file(path)
    with pytest.raises(WeightsError, match=r"conv1.weight: file \[64, 3, 7, 7\] vs network \[32, 3, 7, 7\]"):
        load_torchvision_weights(ResNetEncoder(18, width=0.5), path)


@pytest.mark.parametrize("size", [(64, 64), (96, 320), (50, 70)])
@pytest.mark.parametrize("width", [0.0625, 0.25])
def test_feature_shapes(size, width):
    h, w = size
    encoder = ResNetEncoder(18, width=width)
    feats = encoder(torch.rand(2, 3, h, w))
    assert encoder.num_ch_enc == [max(1, round(c * width)) for c in (64, 64, 128, 256, 512)]
    assert len(feats) == 5
    for i, f in enumerate(feats):
        hh, ww = h, w
        for _ in range(i + 1):
            hh, ww = math.ceil(hh / 2), math.ceil(ww / 2)
        assert f.shape == (2, encoder.num_ch_enc[i], hh, ww)


def test_input_is_normalised_and_checked():
    encoder = ResNetEncoder(18, width=0.0625).eval()
    torch.nn.init.zeros_(encoder.bn1.running_mean)
    torch.nn.init.uniform_(encoder.bn1.bias, -1.0, 1.0)
    # an image of the normalisation mean is all zeros after normalisation: conv1 (no bias) -> 0
    with torch.no_grad():
        f0 = encoder(torch.full((1, 3, 32, 32), 0.45))[0]
    bn_out = encoder.bn1.bias.view(1, -1, 1, 1).clamp(min=0).expand_as(f0)
    torch.testing.assert_close(f0, bn_out)
    with pytest.raises(ShapeError, match="images"):
        encoder(torch.rand(1, 6, 32, 32))
    with pytest.raises(ValueError, match="num_layers"):
        ResNetEncoder(50)


def test_folding_batch_norm_keeps_the_maps_and_leaves_the_encoder_alone():
    torch.manual_seed(0)
    enc = ResNetEncoder(18, width=0.25)
    # non-trivial statistics and affine parameters, as after training
    for m in enc.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    folded = fold_batchnorm(enc)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert enc.training and any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    assert all(torch.equal(before[k], v) for k, v in enc.state_dict().items())
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        for a, b in zip(enc.eval()(x), folded(x), strict=True):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-4)
