"""ResNet encoder with torchvision's parameter names (the depth encoder DEnc).

The layers follow torchvision's ``resnet18``/``resnet34`` (BasicBlock, [2, 2, 2, 2] / [3, 4, 6, 3])
and are named as there (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0``, ...), so
a torchvision weights file loads key for key; there is no ``fc``. As in Monodepth2 the input is
normalised inside, k images may be stacked along channels, and the five feature maps at 1/2 ... 1/32
of the input are returned.
"""

from __future__ import annotations

import copy
from os import PathLike

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from ltmvo.errors import ShapeError, check_shape
from ltmvo.nn.weights import load_into, read_weights, state_dict_from

__all__ = ["ResNetEncoder", "fold_batchnorm", "load_torchvision_weights", "scaled_channels"]

_BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}
_STAGE_CHANNELS = (64, 128, 256, 512)


def scaled_channels(channels: int, width: float) -> int:
    """``channels * width`` rounded, at least 1: how every width multiplier in ltmvo.nn scales."""
    return max(1, int(round(channels * width)))


class BasicBlock(nn.Module):
    """torchvision's two-conv residual block (names ``conv1 bn1 conv2 bn2 downsample``)."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride, bias=False), nn.BatchNorm2d(channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetEncoder(nn.Module):
    """ResNet-18/34 feature pyramid.

    Args:
        num_layers: 18 or 34.
        num_input_images: k images concatenated along channels (conv1 takes 3k channels).
        width: channel multiplier; 1.0 is torchvision's network.

    Attributes:
        num_ch_enc: channels of the five returned maps, ``[64, 64, 128, 256, 512] * width``.

    Example:
        >>> enc = ResNetEncoder(18, width=0.25)
        >>> [f.shape[1:] for f in enc(torch.rand(1, 3, 64, 96))][-1]
        torch.Size([128, 2, 3])
    """

    def __init__(self, num_layers: int = 18, num_input_images: int = 1, width: float = 1.0) -> None:
        super().__init__()
        if num_layers not in _BLOCKS:
            raise ValueError(f"num_layers: expected one of {sorted(_BLOCKS)}, got {num_layers}")
        if num_input_images < 1:
            raise ValueError(f"num_input_images: expected >= 1, got {num_input_images}")
        if width <= 0:
            raise ValueError(f"width: expected > 0, got {width}")
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        stages = [scaled_channels(c, width) for c in _STAGE_CHANNELS]
        self.num_ch_enc = [stages[0], *stages]
        self.conv1 = nn.Conv2d(3 * num_input_images, stages[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(stages[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        in_channels = stages[0]
        for i, (blocks, channels) in enumerate(zip(_BLOCKS[num_layers], stages, strict=True)):
            stride = 1 if i == 0 else 2
            layer = [BasicBlock(in_channels, channels, stride)]
            layer += [BasicBlock(channels, channels) for _ in range(blocks - 1)]
            self.add_module(f"layer{i + 1}", nn.Sequential(*layer))
            in_channels = channels
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """Encode.

        Args:
            images: ``[B, 3k, H, W]`` in [0, 1] (k = ``num_input_images``).

        Returns:
            Five maps ``[B, num_ch_enc[i], ceil(H / 2^(i+1)), ceil(W / 2^(i+1))]``, i = 0..4.
        """
        check_shape(images, ["B", 3 * self.num_input_images, "H", "W"], "images")
        x = (images - 0.45) / 0.225
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def fold_batchnorm(encoder: ResNetEncoder) -> ResNetEncoder:
    """An inference copy of ``encoder`` with every batch norm folded into the convolution before it.

    In eval mode a BatchNorm2d is an affine map per channel, so conv + BN is one convolution with a
    bias (``torch.nn.utils.fusion.fuse_conv_bn_eval``); the BN modules become ``nn.Identity``. The
    copy computes the same maps as ``encoder.eval()`` (to float rounding) in 20 fewer layers, which
    is what a batch-1 streaming step pays for (on a CPU mostly per-layer overhead). ``encoder`` is
    not changed; the copy does not follow later changes of its weights and cannot be trained.
    """
    folded = copy.deepcopy(encoder).eval()
    blocks = [m for m in folded.modules() if isinstance(m, BasicBlock)]
    pairs = [(folded, "conv1", "bn1")] + [(b, c, n) for b in blocks for c, n in (("conv1", "bn1"), ("conv2", "bn2"))]
    for owner, conv, norm in pairs:
        setattr(owner, conv, fuse_conv_bn_eval(getattr(owner, conv), getattr(owner, norm)))
        setattr(owner, norm, nn.Identity())
    for block in blocks:
        if block.downsample is not None:
            block.downsample = nn.Sequential(fuse_conv_bn_eval(block.downsample[0], block.downsample[1]), nn.Identity())
    for p in folded.parameters():
        p.requires_grad_(False)
    return folded


def load_torchvision_weights(encoder: ResNetEncoder, path: str | PathLike[str]) -> None:
    """Load a local torchvision ResNet weights file (e.g. ``resnet18-f37072fd.pth``) into ``encoder``.

    ``fc.*`` is ignored. For k input images, ``conv1.weight`` is tiled k times along its input
    channels and divided by k (Monodepth2's rule), so k identical frames give the single-image
    response. Files older than BatchNorm's ``num_batches_tracked`` load as well.

    Args:
        encoder: a width-1.0 encoder with the file's depth.
        path: the ``.pth`` file (a plain state dict, or a dict with a ``state_dict`` entry).

    Raises:
        FileNotFoundError: no such file.
        WeightsError: unsafe/unreadable file, or keys/shapes that do not match (listed).
    """
    state = state_dict_from(read_weights(path), path)
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    k = encoder.num_input_images
    if k > 1 and "conv1.weight" in state:
        w = state["conv1.weight"]
        if w.ndim != 4 or w.shape[1] != 3:
            raise ShapeError(f"{path}: conv1.weight: expected [C, 3, kh, kw], got {list(w.shape)}")
        state["conv1.weight"] = torch.cat([w] * k, dim=1) / k
    optional = [name for name in encoder.state_dict() if name.endswith("num_batches_tracked")]
    load_into(
        encoder,
        state,
        path,
        optional=optional,
        hint=f"expected a torchvision resnet{encoder.num_layers} file and an encoder of width 1.0",
    )
