"""Depth network: Monodepth2's decoder layout, output scales, disp_to_depth."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.config import ModelConfig
from ltmvo.errors import ShapeError
from ltmvo.nn.depth_net import DepthNet, build_depth_net, disp_to_depth

# Monodepth2's DepthDecoder on ResNet-18 (networks/depth_decoder.py): for i = 4..0,
# upconv(i, 0): in -> out, upconv(i, 1): out + skip -> out; dispconv(s): dec[s] -> 1.
MONODEPTH2_DECODER = {
    4: ((512, 256), (512, 256)),
    3: ((256, 128), (256, 128)),
    2: ((128, 64), (128, 64)),
    1: ((64, 32), (96, 32)),
    0: ((32, 16), (16, 16)),
}


def test_decoder_layout_is_monodepth2():
    decoder = DepthNet(18).decoder
    for i, (up0, up1) in MONODEPTH2_DECODER.items():
        assert decoder.upconv0[i].conv.conv.weight.shape == (up0[1], up0[0], 3, 3)
        assert decoder.upconv1[i].conv.conv.weight.shape == (up1[1], up1[0], 3, 3)
        assert isinstance(decoder.upconv0[i].conv.pad, torch.nn.ReflectionPad2d)
        assert isinstance(decoder.upconv0[i].nonlin, torch.nn.ELU)
    for s in range(4):
        assert decoder.dispconv[str(s)].conv.weight.shape == (1, MONODEPTH2_DECODER[s][0][1], 3, 3)


@pytest.mark.parametrize("size", [(64, 64), (64, 192), (96, 320)])
@pytest.mark.parametrize("width", [0.0625, 0.125])
def test_output_scales_and_range(size, width):
    h, w = size
    net = DepthNet(18, width)
    disps, feats = net(torch.rand(2, 3, h, w))
    assert [tuple(d.shape) for d in disps] == [(2, 1, h // 2**s, w // 2**s) for s in range(4)]
    assert [tuple(f.shape[1:]) for f in feats] == [
        (c, h // 2 ** (i + 1), w // 2 ** (i + 1)) for i, c in enumerate(net.encoder.num_ch_enc)
    ]
    assert feats[-1].shape[1] == net.feature_channels == max(1, round(512 * width))
    for d in disps:
        assert bool(((d > 0) & (d < 1)).all())


def test_gradients_reach_every_parameter():
    net = DepthNet(18, 0.0625)
    disps, _ = net(torch.rand(2, 3, 64, 64))
    sum(d.mean() for d in disps).backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_size_must_be_a_multiple_of_32():
    with pytest.raises(ShapeError, match="multiples of 32"):
        DepthNet(18, 0.0625)(torch.rand(1, 3, 64, 80))


def test_build_from_config():
    net = build_depth_net(ModelConfig(channel_scale=0.125, depth_layers=34))
    assert len(net.encoder.layer3) == 6 and net.feature_channels == 64


def test_disp_to_depth_endpoints():
    scaled, depth = disp_to_depth(torch.tensor([0.0, 1.0]), 0.1, 100.0)
    torch.testing.assert_close(depth, torch.tensor([100.0, 0.1]))
    torch.testing.assert_close(scaled, torch.tensor([0.01, 10.0]))
    with pytest.raises(ValueError, match="min_depth"):
        disp_to_depth(torch.tensor([0.5]), 1.0, 0.5)


@given(
    st.lists(st.floats(0.0, 1.0), min_size=2, max_size=8),
    st.floats(0.01, 1.0),
    st.floats(2.0, 500.0),
)
def test_disp_to_depth_is_monotone_and_in_range(values, min_depth, max_depth):
    disp = torch.tensor(sorted(values), dtype=torch.float64)
    scaled, depth = disp_to_depth(disp, min_depth, max_depth)
    torch.testing.assert_close(scaled * depth, torch.ones_like(depth))
    assert bool((depth >= min_depth * (1 - 1e-9)).all() and (depth <= max_depth * (1 + 1e-9)).all())
    assert bool((depth[1:] <= depth[:-1]).all())
