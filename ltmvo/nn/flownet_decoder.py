"""FlowNet-S's expanding part, and the whole flow network, with FlowNetPytorch's parameter names.

As ClementPinard/FlowNetPytorch's ``FlowNetS(batchNorm=False)``: at each scale from 1/64 to 1/4 a
3x3 conv (``predict_flowK``, no bias) predicts two flow channels from the features; the flow is
upsampled by a 4x4 stride-2 transposed conv (``upsampled_flowK_to_J``, no bias), the features by
another (``deconvJ``: ``Sequential(ConvTranspose2d(bias=False), LeakyReLU(0.1))``), and both are
concatenated with the encoder's skip map of the finer scale: ``cat(skip, deconv, flow)``. Upsampled
maps are cropped to the skip map's size (top-left), as FlowNetPytorch's ``crop_like``.

Flows are predicted divided by ``div_flow`` (FlowNetPytorch: 20) and in pixels of the *input* at
every scale (targets are area-averaged, not rescaled, in the loss); :meth:`FlowNetS.flow` turns
the finest prediction into a full-resolution flow in pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import torch
import torch.nn.functional as F
from torch import nn

from ltmvo.nn.flownet import _DECODER_PREFIXES, FlowNetSEncoder, FlowNetSFeatures, flownet_init_
from ltmvo.nn.resnet import scaled_channels
from ltmvo.nn.weights import load_into, read_weights, state_dict_from

__all__ = ["DIV_FLOW", "FlowNetSDecoder", "FlowNetS", "flownets_state_dict", "load_flownets_weights", "upsample_flow"]

DIV_FLOW = 20.0
"""FlowNetPytorch's ``div_flow``: the network predicts flow / 20."""

# output channels of deconv5 .. deconv2 at width 1, and the skip maps' channels at those scales
_DECONV = (512, 256, 128, 64)
_SKIP = (512, 512, 256, 128)  # conv5_1, conv4_1, conv3_1, conv2
_TOP = 1024  # conv6_1


def _crop_like(x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return x[:, :, : target.shape[2], : target.shape[3]]


class FlowNetSDecoder(nn.Module):
    """FlowNet-S's expanding part: multi-scale flow from the encoder's :class:`FlowNetSFeatures`.

    Args:
        width: channel multiplier, the encoder's (1.0: FlowNet-S).

    Example:
        >>> enc, dec = FlowNetSEncoder(0.125), FlowNetSDecoder(0.125)
        >>> [f.shape[2:] for f in dec(enc.features(torch.rand(1, 3, 64, 128), torch.rand(1, 3, 64, 128)))]
        [torch.Size([16, 32]), torch.Size([8, 16]), torch.Size([4, 8]), torch.Size([2, 4]), torch.Size([1, 2])]
    """

    def __init__(self, width: float = 1.0) -> None:
        super().__init__()
        if width <= 0:
            raise ValueError(f"width: expected > 0, got {width}")
        top = scaled_channels(_TOP, width)
        self.predict_flow6 = nn.Conv2d(top, 2, 3, 1, 1, bias=False)
        below = top  # channels of the map the next deconv and flow predictor read
        for level, (deconv, skip) in zip((5, 4, 3, 2), zip(_DECONV, _SKIP, strict=True)):
            out = scaled_channels(deconv, width)
            upconv = nn.ConvTranspose2d(below, out, 4, 2, 1, bias=False)
            self.add_module(f"deconv{level}", nn.Sequential(upconv, nn.LeakyReLU(0.1, inplace=True)))
            below = scaled_channels(skip, width) + out + 2
            self.add_module(f"predict_flow{level}", nn.Conv2d(below, 2, 3, 1, 1, bias=False))
            self.add_module(f"upsampled_flow{level + 1}_to_{level}", nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False))
        # FlowNetPytorch's init: He-normal for LeakyReLU(0.1) on convs and transposed convs
        flownet_init_(self)
        for m in self.modules():
            if isinstance(m, nn.ConvTranspose2d):
                nn.init.kaiming_normal_(m.weight, a=0.1)

    def forward(self, features: FlowNetSFeatures) -> list[torch.Tensor]:
        """Predict flow at every scale.

        Args:
            features: the encoder's maps of a ``[B, 3, H, W]`` pair.

        Returns:
            ``[flow2, flow3, flow4, flow5, flow6]``, finest first: ``[B, 2, h_k, w_k]`` at the sizes
            of conv2 ... conv6_1's outputs (1/4 ... 1/64 of H, W), (u, v) / ``DIV_FLOW`` in pixels
            of the input.
        """
        skips = (features.conv5, features.conv4, features.conv3, features.conv2)
        x = features.conv6
        flow = self.predict_flow6(x)
        flows = [flow]
        for level, skip in zip((5, 4, 3, 2), skips, strict=True):
            up_flow = _crop_like(getattr(self, f"upsampled_flow{level + 1}_to_{level}")(flow), skip)
            up_x = _crop_like(getattr(self, f"deconv{level}")(x), skip)
            x = torch.cat([skip, up_x, up_flow], dim=1)
            flow = getattr(self, f"predict_flow{level}")(x)
            flows.append(flow)
        return flows[::-1]


class FlowNetS(nn.Module):
    """FlowNet-S: the encoder (PEnc) and its expanding part.

    Args:
        encoder: a :class:`FlowNetSEncoder`.
        decoder: a :class:`FlowNetSDecoder` of the same width.

    The parameters live in ``encoder`` and ``decoder``; :func:`flownets_state_dict` gives them
    under FlowNetPytorch's flat key names (``conv1.0.weight``, ``deconv5.0.weight``, ...).

    Example:
        >>> net = FlowNetS.of_width(0.125)
        >>> net.flow(torch.rand(1, 3, 64, 128), torch.rand(1, 3, 64, 128)).shape
        torch.Size([1, 2, 64, 128])
    """

    def __init__(self, encoder: FlowNetSEncoder, decoder: FlowNetSDecoder) -> None:
        super().__init__()
        if encoder.out_channels != decoder.predict_flow6.in_channels:
            raise ValueError(
                f"decoder: expects {decoder.predict_flow6.in_channels} input channels, the encoder gives "
                f"{encoder.out_channels} (build both with the same width)"
            )
        self.encoder = encoder
        self.decoder = decoder

    @classmethod
    def of_width(cls, width: float) -> FlowNetS:
        """A freshly initialised network with channels ``* width``."""
        return cls(FlowNetSEncoder(width), FlowNetSDecoder(width))

    def forward(self, earlier: torch.Tensor, later: torch.Tensor) -> list[torch.Tensor]:
        """Multi-scale flow from ``earlier`` to ``later`` (both ``[B, 3, H, W]`` in [0, 1]).

        Returns:
            ``[flow2, ..., flow6]`` as :meth:`FlowNetSDecoder.forward`, flow / ``DIV_FLOW``.
        """
        return self.decoder(self.encoder.features(earlier, later))

    def flow(self, earlier: torch.Tensor, later: torch.Tensor) -> torch.Tensor:
        """The full-resolution flow in pixels: ``DIV_FLOW`` x flow2, bilinearly upsampled.

        Args:
            earlier: ``[B, 3, H, W]`` in [0, 1], frame 1.
            later: ``[B, 3, H, W]`` in [0, 1], frame 2.

        Returns:
            ``[B, 2, H, W]`` (u, v): frame-1 pixel p moves to p + flow(p) in frame 2.
        """
        return upsample_flow(self(earlier, later)[0], earlier.shape[-2:])


class FlowNetSLayers(nn.Module):
    """A view of a :class:`FlowNetS`'s layers under FlowNetPytorch's flat names (shared parameters)."""

    def __init__(self, model: FlowNetS) -> None:
        super().__init__()
        for name, layer in [*model.encoder.named_children(), *model.decoder.named_children()]:
            self.add_module(name, layer)


def flownets_state_dict(model: FlowNetS) -> dict[str, torch.Tensor]:
    """``model``'s parameters under FlowNetPytorch's key names (``conv1.0.weight``, ``deconv5.0.weight``, ...)."""
    return FlowNetSLayers(model).state_dict()


def upsample_flow(flow2: torch.Tensor, size: Sequence[int]) -> torch.Tensor:
    """``DIV_FLOW * flow2`` resized bilinearly to ``size`` (as FlowNetPytorch's ``realEPE``).

    Args:
        flow2: ``[B, 2, h, w]`` network output (flow / ``DIV_FLOW``, in pixels of the input).
        size: ``(H, W)`` of the input.

    Returns:
        ``[B, 2, H, W]`` flow in pixels.
    """
    return DIV_FLOW * F.interpolate(flow2, size=tuple(size), mode="bilinear", align_corners=False)


def load_flownets_weights(model: FlowNetS, path: str | PathLike[str]) -> None:
    """Load a whole FlowNet-S checkpoint (encoder and expanding part) into ``model``.

    Args:
        model: the network, of the file's width.
        path: the checkpoint.

    Reads FlowNetPytorch's ``flownets_EPE1.951.pth.tar`` layout (a dict whose ``state_dict`` holds
    ``conv*``, ``deconv*``, ``predict_flow*`` and ``upsampled_flow*`` keys) and this project's
    procedural pretraining checkpoints, which have the same keys. Strict: every key and shape must
    match (:func:`ltmvo.nn.flownet.load_flownet_weights` loads the encoder alone).

    Raises:
        FileNotFoundError: no such file.
        WeightsError: unsafe/unreadable file, or keys/shapes that do not match (listed).
    """
    state = state_dict_from(read_weights(path), path)
    hint = "expected a whole FlowNetS(batchNorm=False) checkpoint of the network's width"
    if not any(k.startswith(_DECODER_PREFIXES) for k in state):
        hint = "the file has no expanding part (deconv*, predict_flow*, upsampled_flow*): an encoder-only file?"
    load_into(FlowNetSLayers(model), state, path, hint=hint)
