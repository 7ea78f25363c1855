"""FlowNet-S's expanding part: FlowNetPytorch's names and shapes, whole-checkpoint loading, scales."""

from __future__ import annotations

import pytest
import torch

from ltmvo.nn.flownet import FlowNetSEncoder, load_flownet_weights
from ltmvo.nn.flownet_decoder import FlowNetS, FlowNetSDecoder, flownets_state_dict, load_flownets_weights
from ltmvo.nn.weights import WeightsError
from tests.nn.test_nn_flownet import FLOWNETS_DECODER, FLOWNETS_ENCODER  # FlowNetPytorch's FlowNetS(batchNorm=False)


@pytest.fixture(scope="module")
def full_width() -> FlowNetS:
    return FlowNetS.of_width(1.0)


def test_decoder_names_and_shapes_are_flownets(full_width):
    assert {k: list(v.shape) for k, v in full_width.decoder.state_dict().items()} == FLOWNETS_DECODER


def test_flat_state_dict_is_a_flownetpytorch_checkpoint(full_width):
    shapes = {k: list(v.shape) for k, v in flownets_state_dict(full_width).items()}
    assert shapes == {**FLOWNETS_ENCODER, **FLOWNETS_DECODER}


def flownetpytorch_file(path, model: FlowNetS, seed: int = 1) -> dict[str, torch.Tensor]:
    """A ``flownets_EPE1.951.pth.tar``-like file with random values for every key of ``model``."""
    g = torch.Generator().manual_seed(seed)
    state = {k: torch.randn(v.shape, generator=g) for k, v in flownets_state_dict(model).items()}
    torch.save({"epoch": 300, "arch": "flownets", "state_dict": state, "best_EPE": 1.951, "div_flow": 20}, path)
    return state


def test_whole_checkpoint_loads_into_encoder_and_decoder(tmp_path):
    model = FlowNetS.of_width(0.25)
    state = flownetpytorch_file(tmp_path / "flownets.pth.tar", model)
    load_flownets_weights(model, tmp_path / "flownets.pth.tar")
    loaded = flownets_state_dict(model)
    assert all(torch.equal(loaded[k], v) for k, v in state.items())
    # the encoder-only loader reads the same file and ignores the expanding part
    encoder = FlowNetSEncoder(0.25)
    load_flownet_weights(encoder, tmp_path / "flownets.pth.tar")
    assert all(torch.equal(v, state[k]) for k, v in encoder.state_dict().items())


def test_whole_checkpoint_mismatches_are_named(tmp_path):
    model = FlowNetS.of_width(0.125)
    flownetpytorch_file(tmp_path / "wide.pth", FlowNetS.of_width(0.25))
    with pytest.raises(WeightsError, match=r"wide\.pth.*shape mismatches"):
        load_flownets_weights(model, tmp_path / "wide.pth")
    torch.save({"state_dict": FlowNetSEncoder(0.125).state_dict()}, tmp_path / "encoder.pth")
    with pytest.raises(WeightsError, match=r"missing keys \(13\).*no expanding part"):
        load_flownets_weights(model, tmp_path / "encoder.pth")


@pytest.mark.parametrize("size", [(64, 128), (70, 130), (64, 64)])
def test_multiscale_outputs_follow_the_encoder_grid(size):
    torch.manual_seed(0)
    model = FlowNetS.of_width(0.0625)
    a, b = torch.rand(2, 3, *size), torch.rand(2, 3, *size)
    features = model.encoder.features(a, b)
    flows = model(a, b)
    assert [f.shape[2:] for f in flows] == [x.shape[2:] for x in features[:5]]
    assert all(f.shape[:2] == (2, 2) for f in flows)
    assert model.flow(a, b).shape == (2, 2, *size)


def test_features_leave_forward_unchanged():
    encoder = FlowNetSEncoder(0.0625)
    a, b = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    features = encoder.features(a, b)
    assert torch.equal(features.conv6, encoder(a, b))
    assert [f.shape[1] for f in features] == [8, 16, 32, 32, 64]


def test_widths_must_agree():
    with pytest.raises(ValueError, match="decoder"):
        FlowNetS(FlowNetSEncoder(0.25), FlowNetSDecoder(0.125))
    with pytest.raises(ValueError, match="width"):
        FlowNetSDecoder(0.0)
