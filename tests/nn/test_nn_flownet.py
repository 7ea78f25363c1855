"""FlowNet-S encoder: FlowNetPytorch's names and shapes, checkpoint loading, output grid."""

from __future__ import annotations

import math

import pytest
import torch

from ltmvo.nn.flownet import FLOWNET_MEAN, FlowNetSEncoder, load_flownet_weights
from ltmvo.nn.weights import WeightsError

# FlowNetPytorch models/FlowNetS.py, FlowNetS(batchNorm=False): conv(in, out, kernel, stride) blocks,
# each Sequential(Conv2d(bias=True), LeakyReLU(0.1)).
FLOWNETS_ENCODER = {
    "conv1.0.weight": [64, 6, 7, 7],
    "conv1.0.bias": [64],
    "conv2.0.weight": [128, 64, 5, 5],
    "conv2.0.bias": [128],
    "conv3.0.weight": [256, 128, 5, 5],
    "conv3.0.bias": [256],
    "conv3_1.0.weight": [256, 256, 3, 3],
    "conv3_1.0.bias": [256],
    "conv4.0.weight": [512, 256, 3, 3],
    "conv4.0.bias": [512],
    "conv4_1.0.weight": [512, 512, 3, 3],
    "conv4_1.0.bias": [512],
    "conv5.0.weight": [512, 512, 3, 3],
    "conv5.0.bias": [512],
    "conv5_1.0.weight": [512, 512, 3, 3],
    "conv5_1.0.bias": [512],
    "conv6.0.weight": [1024, 512, 3, 3],
    "conv6.0.bias": [1024],
    "conv6_1.0.weight": [1024, 1024, 3, 3],
    "conv6_1.0.bias": [1024],
}
# its decoder (ConvTranspose2d weights are [in, out, k, k]; no biases), which the loader ignores
FLOWNETS_DECODER = {
    "deconv5.0.weight": [1024, 512, 4, 4],
    "deconv4.0.weight": [1026, 256, 4, 4],
    "deconv3.0.weight": [770, 128, 4, 4],
    "deconv2.0.weight": [386, 64, 4, 4],
    "predict_flow6.weight": [2, 1024, 3, 3],
    "predict_flow5.weight": [2, 1026, 3, 3],
    "predict_flow4.weight": [2, 770, 3, 3],
    "predict_flow3.weight": [2, 386, 3, 3],
    "predict_flow2.weight": [2, 194, 3, 3],
    "upsampled_flow6_to_5.weight": [2, 2, 4, 4],
    "upsampled_flow5_to_4.weight": [2, 2, 4, 4],
    "upsampled_flow4_to_3.weight": [2, 2, 4, 4],
    "upsampled_flow3_to_2.weight": [2, 2, 4, 4],
}
STRIDES = [2, 2, 2, 1, 2, 1, 2, 1, 2, 1]


def flownets_checkpoint(path, *, extra: dict | None = None, drop: str | None = None) -> dict[str, torch.Tensor]:
    """A file laid out like ``flownets_EPE1.951.pth.tar`` (random encoder values), written to ``path``."""
    g = torch.Generator().manual_seed(0)
    state = {k: torch.randn(s, generator=g) * 0.01 for k, s in FLOWNETS_ENCODER.items()}
    state.update({k: torch.zeros(s) for k, s in FLOWNETS_DECODER.items()})
    state.update(extra or {})
    if drop:
        del state[drop]
    torch.save({"epoch": 300, "arch": "flownets", "state_dict": state, "best_EPE": 1.951, "div_flow": 20}, path)
    return state


@pytest.fixture(scope="module")
def full_encoder() -> FlowNetSEncoder:
    return FlowNetSEncoder(1.0)


def test_names_and_shapes_are_flownets(full_encoder):
    assert {k: list(v.shape) for k, v in full_encoder.state_dict().items()} == FLOWNETS_ENCODER


def test_output_at_paper_size_is_1024x3x10(full_encoder):
    with torch.no_grad():
        out = full_encoder(torch.rand(1, 3, 192, 640), torch.rand(1, 3, 192, 640))
    assert out.shape == (1, 1024, 3, 10)


def test_load_checkpoint_strictly_ignoring_decoder(tmp_path, full_encoder):
    path = tmp_path / "flownets_EPE1.951.pth.tar"
    state = flownets_checkpoint(path)
    load_flownet_weights(full_encoder, path)
    for name in FLOWNETS_ENCODER:
        assert torch.equal(full_encoder.state_dict()[name], state[name]), name


def test_checkpoint_mismatches_are_refused_clearly(tmp_path, full_encoder):
    path = tmp_path / "flownets.pth.tar"
    flownets_checkpoint(path, drop="conv4_1.0.bias")
    with pytest.raises(WeightsError, match=r"missing keys \(1\): conv4_1\.0\.bias"):
        load_flownet_weights(full_encoder, path)
    flownets_checkpoint(path, extra={"conv7.0.weight": torch.zeros(1)})
    with pytest.raises(WeightsError, match=r"unexpected keys \(1\): conv7\.0\.weight"):
        load_flownet_weights(full_encoder, path)
    with pytest.raises(WeightsError, match="shape mismatches"):
        load_flownet_weights(FlowNetSEncoder(0.5), tmp_path / "flownets.pth.tar")


def test_batchnorm_variant_is_refused_with_a_hint(tmp_path):
    encoder = FlowNetSEncoder(0.0625)
    state = {}
    for name, conv in encoder.named_children():
        c = conv[0].out_channels
        state[f"{name}.0.weight"] = conv[0].weight.detach().clone()
        state.update({f"{name}.1.{k}": torch.ones(c) for k in ("weight", "bias", "running_mean", "running_var")})
    path = tmp_path / "flownets_bn_EPE2.459.pth.tar"
    torch.save({"state_dict": state}, path)
    with pytest.raises(WeightsError, match="batch-norm variant") as info:
        load_flownet_weights(encoder, path)
    assert "conv1.0.bias" in str(info.value) and "conv1.1.running_mean" in str(info.value)


@pytest.mark.parametrize("size", [(64, 64), (64, 192), (96, 320), (70, 130)])
def test_output_grid(size):
    h, w = size
    encoder = FlowNetSEncoder(0.0625)
    out = encoder(torch.rand(2, 3, h, w), torch.rand(2, 3, h, w))
    for s in STRIDES:
        h, w = math.ceil(h / s), math.ceil(w / s)
    assert out.shape == (2, 64, h, w)


def test_frames_are_mean_subtracted_and_ordered():
    encoder = FlowNetSEncoder(0.0625)
    mean_image = torch.tensor(FLOWNET_MEAN).view(1, 3, 1, 1).expand(1, 3, 64, 64)
    # biases start at zero: the mean colour is the zero input, which every layer maps to zero
    assert torch.equal(encoder(mean_image, mean_image), torch.zeros(1, 64, 1, 1))
    a, b = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    assert not torch.allclose(encoder(a, b), encoder(b, a))
    with torch.no_grad():
        encoder.conv1[0].weight[:, 3:] = 0.0  # blind to the later frame
    torch.testing.assert_close(encoder(a, b), encoder(a, torch.rand(1, 3, 64, 64)))
