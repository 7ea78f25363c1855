"""FlowNet-S encoder (the pose encoder PEnc) with FlowNetPytorch's parameter names.

FlowNet-S (Dosovitskiy et al., 2015) without batch norm, conv1 ... conv6_1, as in
ClementPinard/FlowNetPytorch's ``FlowNetS(batchNorm=False)``: each layer is a Sequential of a
Conv2d (index 0, with bias) and LeakyReLU(0.1), so ``conv3_1.0.weight`` etc. match that project's
checkpoints. The two frames are concatenated along channels, earlier frame first, after
subtracting FlowNetPytorch's training mean. At 192 x 640 the output is 1024 x 3 x 10.
"""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike
from typing import NamedTuple

import torch
from torch import nn

from ltmvo.errors import ShapeError, check_shape
from ltmvo.nn.resnet import scaled_channels
from ltmvo.nn.weights import load_into, read_weights, state_dict_from

__all__ = [
    "FlowNetSEncoder",
    "FlowNetSFeatures",
    "load_flownet_weights",
    "load_flownet_state",
    "flownet_init_",
    "FLOWNET_MEAN",
]

FLOWNET_MEAN = (0.45, 0.432, 0.411)
"""RGB mean FlowNetPytorch subtracts from [0, 1] images (std 1)."""

# name, kernel, stride, output channels at width 1
_LAYERS = (
    ("conv1", 7, 2, 64),
    ("conv2", 5, 2, 128),
    ("conv3", 5, 2, 256),
    ("conv3_1", 3, 1, 256),
    ("conv4", 3, 2, 512),
    ("conv4_1", 3, 1, 512),
    ("conv5", 3, 2, 512),
    ("conv5_1", 3, 1, 512),
    ("conv6", 3, 2, 1024),
    ("conv6_1", 3, 1, 1024),
)
_DECODER_PREFIXES = ("deconv", "predict_flow", "upsampled_flow")
# the layers whose outputs the expanding part reads
_SKIPS = ("conv2", "conv3_1", "conv4_1", "conv5_1", "conv6_1")


class FlowNetSFeatures(NamedTuple):
    """The encoder's maps at each scale of FlowNet-S's expanding part, finest first.

    With an input of ``[B, 3, H, W]`` and c(n) = ``scaled_channels(n, width)``:

    Attributes:
        conv2: ``[B, c(128), H/4, W/4]``.
        conv3: ``[B, c(256), H/8, W/8]`` (conv3_1's output).
        conv4: ``[B, c(512), H/16, W/16]`` (conv4_1's).
        conv5: ``[B, c(512), H/32, W/32]`` (conv5_1's).
        conv6: ``[B, c(1024), H/64, W/64]`` (conv6_1's; the encoder's output).
    """

    conv2: torch.Tensor
    conv3: torch.Tensor
    conv4: torch.Tensor
    conv5: torch.Tensor
    conv6: torch.Tensor


def flownet_init_(module: nn.Module) -> nn.Module:
    """FlowNetPytorch's initialisation, in place, for every Conv2d in ``module``: He-normal for
    LeakyReLU(0.1), zero bias. Returns ``module``.

    The pose nets give it to every convolution after the encoder too (1x1 reductions, ConvLSTM
    gates, fusion, heads): under PyTorch's default init each of those layers shrinks the part of
    the activations that depends on the input, and at the tiny preset the output varied by 1e-6 of
    its constant part at initialisation, so training moved the biases and the pose stayed constant.
    """
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, a=0.1)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return module


class FlowNetSEncoder(nn.Module):
    """FlowNet-S contracting part on a pair of frames.

    Args:
        width: channel multiplier; 1.0 is FlowNet-S.

    Attributes:
        width: the channel multiplier.
        out_channels: channels of the output, ``1024 * width``.

    Example:
        >>> enc = FlowNetSEncoder(width=0.0625)
        >>> enc(torch.rand(2, 3, 192, 640), torch.rand(2, 3, 192, 640)).shape
        torch.Size([2, 64, 3, 10])
    """

    def __init__(self, width: float = 1.0) -> None:
        super().__init__()
        if width <= 0:
            raise ValueError(f"width: expected > 0, got {width}")
        self.width = float(width)
        in_channels = 6
        for name, kernel, stride, channels in _LAYERS:
            out = scaled_channels(channels, width)
            conv = nn.Conv2d(in_channels, out, kernel, stride, (kernel - 1) // 2, bias=True)
            self.add_module(name, flownet_init_(nn.Sequential(conv, nn.LeakyReLU(0.1, inplace=True))))
            in_channels = out
        self.out_channels = in_channels
        self.register_buffer("mean", torch.tensor(FLOWNET_MEAN).view(1, 3, 1, 1), persistent=False)

    def forward(self, earlier: torch.Tensor, later: torch.Tensor) -> torch.Tensor:
        """Encode the motion from ``earlier`` to ``later``.

        Args:
            earlier: ``[B, 3, H, W]`` in [0, 1] (I_a).
            later: ``[B, 3, H, W]`` in [0, 1] (I_b).

        Returns:
            ``[B, out_channels, h, w]`` with h = H / 64 and w = W / 64 rounded up at each of the
            six stride-2 layers (3 x 10 at 192 x 640).
        """
        return self.features(earlier, later).conv6

    def features(self, earlier: torch.Tensor, later: torch.Tensor) -> FlowNetSFeatures:
        """The maps FlowNet-S's expanding part reads (its skip connections), and the output.

        Args:
            earlier: ``[B, 3, H, W]`` in [0, 1] (I_a).
            later: ``[B, 3, H, W]`` in [0, 1] (I_b).

        Returns:
            the outputs of conv2, conv3_1, conv4_1, conv5_1 and conv6_1, at 1/4 ... 1/64 of the
            input (each halving rounded up); ``conv6`` is what :meth:`forward` returns.
        """
        check_shape(earlier, ["B", 3, "H", "W"], "earlier")
        check_shape(later, ["B", 3, "H", "W"], "later")
        if earlier.shape != later.shape:
            raise ShapeError(f"earlier and later: shapes differ, {list(earlier.shape)} vs {list(later.shape)}")
        x = torch.cat([earlier - self.mean, later - self.mean], dim=1)
        kept = []
        for name, *_ in _LAYERS:
            x = getattr(self, name)(x)
            if name in _SKIPS:
                kept.append(x)
        return FlowNetSFeatures(*kept)


def load_flownet_weights(encoder: FlowNetSEncoder, path: str | PathLike[str]) -> None:
    """Load a local FlowNetPytorch FlowNet-S checkpoint (e.g. ``flownets_EPE1.951.pth.tar``).

    The file is a dict whose ``state_dict`` entry (or the file itself) holds ``convX.0.weight`` /
    ``convX.0.bias`` and decoder keys (``deconv*``, ``predict_flow*``, ``upsampled_flow*``),
    which are ignored. The batch-norm variant (``flownets_bn``) does not fit this encoder.

    Args:
        encoder: an encoder of the file's width (1.0 for FlowNetPytorch's files; this project's
            procedural pretraining records its width in the file).
        path: the checkpoint.

    Raises:
        FileNotFoundError: no such file.
        WeightsError: unsafe/unreadable file, or keys/shapes that do not match (listed).
    """
    load_flownet_state(encoder, state_dict_from(read_weights(path), path), path)


def load_flownet_state(encoder: FlowNetSEncoder, state: Mapping[str, torch.Tensor], path: str | PathLike[str]) -> None:
    """:func:`load_flownet_weights` on a state dict already read from ``path`` (named in errors)."""
    state = {k: v for k, v in state.items() if not k.startswith(_DECODER_PREFIXES)}
    hint = "expected a FlowNetS(batchNorm=False) checkpoint and an encoder of its width (1.0 for FlowNetPytorch's)"
    if any(k.startswith("conv1.1.") for k in state):
        hint = "this looks like the batch-norm variant (flownets_bn); FlowNetSEncoder has no batch norm"
    load_into(encoder, state, path, hint=hint)
