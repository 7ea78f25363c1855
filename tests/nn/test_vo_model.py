"""ltmvo.nn.vo_model: the depth and pose nets run together on a snippet."""

from __future__ import annotations

import pytest
import torch

from ltmvo.config import ModelConfig, size_preset
from ltmvo.nn.vo_model import VOModel


@pytest.mark.parametrize("variant", ["baseline", "one_layer", "two_layer"])
def test_snippet_outputs_have_the_documented_shapes(variant):
    size = size_preset("smoke")
    model = VOModel.from_config(ModelConfig(pose_net=variant, channel_scale=size.channel_scale))
    b, n = 2, 4
    out = model(torch.rand(b, n, 3, size.height, size.width))
    assert [tuple(d.shape) for d in out.disps] == [(b, n, 1, size.height // 2**s, size.width // 2**s) for s in range(4)]
    assert out.depth_features.shape[:3] == (b, n, model.depth_net.feature_channels)
    assert out.poses["rel"].shape == (b, n - 1, 4, 4)
    assert ("abs" in out.poses) == (variant == "two_layer") == model.has_second_layer


def test_depth_features_reach_the_second_layer():
    """The DEnc map the model passes is the one the pose net fuses: changing it changes T_{0->t}."""
    size = size_preset("smoke")
    torch.manual_seed(0)
    model = VOModel.from_config(ModelConfig(pose_net="two_layer", channel_scale=size.channel_scale)).eval()
    frames = torch.rand(1, 3, 3, size.height, size.width)
    out = model(frames)
    _, features = model.depth(frames)
    torch.testing.assert_close(features, out.depth_features)
    abs_other = model.pose_net(frames, features + 1.0)["abs"]
    assert not torch.allclose(abs_other, out.poses["abs"])


def test_depth_width_widens_the_depth_net_alone_and_the_second_layer_reads_its_channels():
    size = size_preset("smoke")
    narrow = VOModel.from_config(ModelConfig(pose_net="two_layer", channel_scale=size.channel_scale))
    wide = VOModel.from_config(
        ModelConfig(pose_net="two_layer", channel_scale=size.channel_scale, depth_channel_scale=0.25)
    )
    assert wide.depth_net.feature_channels == 4 * narrow.depth_net.feature_channels == 128
    pose_params = [p.shape for p in narrow.pose_net.encoder.parameters()]
    assert [p.shape for p in wide.pose_net.encoder.parameters()] == pose_params  # PEnc keeps ``width``
    out = wide(torch.rand(1, 3, 3, size.height, size.width))
    assert out.depth_features.shape[2] == 128 and out.poses["abs"].shape == (1, 2, 4, 4)
