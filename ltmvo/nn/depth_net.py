"""Depth network: ResNet encoder (DEnc) + Monodepth2's decoder, and ``disp_to_depth``.

The decoder is Monodepth2's (Godard et al., ICCV 2019): for i = 4 .. 0 a 3x3 conv block, nearest
x2 upsampling, concatenation with the encoder map of the same size (i > 0), a second conv block,
and a sigmoid disparity head at scales 0..3. Conv blocks are reflection-padded 3x3 convs + ELU.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from ltmvo.errors import ShapeError, check_shape
from ltmvo.nn.resnet import ResNetEncoder, scaled_channels

if TYPE_CHECKING:
    from ltmvo.config import ModelConfig

__all__ = ["DepthDecoder", "DepthNet", "build_depth_net", "disp_to_depth"]

_DECODER_CHANNELS = (16, 32, 64, 128, 256)


class Conv3x3(nn.Module):
    """Reflection-padded 3x3 convolution."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_channels, out_channels, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """:class:`Conv3x3` followed by ELU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Monodepth2's multi-scale disparity decoder.

    Args:
        num_ch_enc: channels of the five encoder maps (``ResNetEncoder.num_ch_enc``).
        width: multiplier of the decoder channels ``[16, 32, 64, 128, 256]``.
        scales: the scales s whose disparity (at 1/2^s of the input) is predicted.
    """

    def __init__(self, num_ch_enc: list[int], width: float = 1.0, scales: tuple[int, ...] = (0, 1, 2, 3)) -> None:
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc: expected 5 channel counts, got {num_ch_enc}")
        if not scales or any(s not in range(4) for s in scales):
            raise ValueError(f"scales: expected a non-empty subset of 0..3, got {scales}")
        self.scales = tuple(sorted(scales))
        dec = [scaled_channels(c, width) for c in _DECODER_CHANNELS]
        self.num_ch_dec = dec
        self.upconv0 = nn.ModuleList()
        self.upconv1 = nn.ModuleList()
        for i in range(5):
            c_in = num_ch_enc[4] if i == 4 else dec[i + 1]
            self.upconv0.append(ConvBlock(c_in, dec[i]))
            skip = num_ch_enc[i - 1] if i > 0 else 0
            self.upconv1.append(ConvBlock(dec[i] + skip, dec[i]))
        self.dispconv = nn.ModuleDict({str(s): Conv3x3(dec[s], 1) for s in self.scales})

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """Decode.

        Args:
            features: the five encoder maps, the i-th ``[B, num_ch_enc[i], H/2^(i+1), W/2^(i+1)]``.

        Returns:
            Sigmoid disparities in (0, 1), ``[B, 1, H/2^s, W/2^s]`` for each s in ``scales``,
            ordered by s.
        """
        x = features[4]
        disps: dict[int, torch.Tensor] = {}
        for i in range(4, -1, -1):
            x = self.upconv0[i](x)
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = self.upconv1[i](x)
            if i in self.scales:
                disps[i] = torch.sigmoid(self.dispconv[str(i)](x))
        return [disps[s] for s in self.scales]


class DepthNet(nn.Module):
    """Single-image depth: :class:`ResNetEncoder` + :class:`DepthDecoder`.

    Args:
        num_layers: ResNet depth (18 or 34).
        width: channel multiplier of encoder and decoder.

    Example:
        >>> net = DepthNet(width=0.125)
        >>> disps, feats = net(torch.rand(2, 3, 64, 96))
        >>> [d.shape[-2:] for d in disps][:2], feats[-1].shape
        ([torch.Size([64, 96]), torch.Size([32, 48])], torch.Size([2, 64, 2, 3]))
    """

    def __init__(self, num_layers: int = 18, width: float = 1.0) -> None:
        super().__init__()
        self.encoder = ResNetEncoder(num_layers, 1, width)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, width)

    @property
    def feature_channels(self) -> int:
        """Channels of the last encoder map (what the pose net's second layer receives)."""
        return self.encoder.num_ch_enc[-1]

    def forward(self, image: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Predict disparity.

        Args:
            image: ``[B, 3, H, W]`` in [0, 1]; H and W multiples of 32.

        Returns:
            ``(disps, features)``: disparities ``[B, 1, H/2^s, W/2^s]`` for s = 0..3 (sigmoid, in
            (0, 1); see :func:`disp_to_depth`), and the five encoder maps (the last,
            ``[B, feature_channels, H/32, W/32]``, is DEnc(I)).
        """
        check_shape(image, ["B", 3, "H", "W"], "image")
        h, w = image.shape[-2:]
        if h % 32 or w % 32:
            raise ShapeError(f"image: height and width must be multiples of 32, got {h} x {w}")
        features = self.encoder(image)
        return self.decoder(features), features


def disp_to_depth(
    disp: torch.Tensor, min_depth: float = 0.1, max_depth: float = 100.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map sigmoid disparity to depth in [min_depth, max_depth] (Monodepth2's rule).

    Args:
        disp: ``[*]`` in [0, 1].
        min_depth: depth at disparity 1.
        max_depth: depth at disparity 0.

    Returns:
        ``(scaled_disp, depth)``, both shaped like ``disp``: scaled_disp = 1/max + (1/min - 1/max)
        * disp, depth = 1 / scaled_disp.

    Example:
        >>> disp_to_depth(torch.tensor([0.0, 1.0]))[1]
        tensor([100.0000,   0.1000])
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"min_depth, max_depth: expected 0 < min < max, got {min_depth}, {max_depth}")
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1.0 / scaled_disp


def build_depth_net(cfg: ModelConfig) -> DepthNet:
    """The depth network a :class:`~ltmvo.config.ModelConfig` describes."""
    return DepthNet(cfg.depth_layers, cfg.depth_net_channel_scale)
