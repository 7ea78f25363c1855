"""The whole VO model: the depth net and the pose net, run together on a snippet.

A plain ``nn.Module`` (no Lightning), so that training systems, the feature cache and the streaming
agent share one definition. Pose convention: ``"rel"[:, t-1]`` = T^_{t-1->t}, ``"abs"[:, t-1]`` =
T^_{0->t} (T_{a->b} maps camera-a points into camera b).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ltmvo.config import ModelConfig
from ltmvo.errors import check_shape
from ltmvo.nn.depth_net import DepthNet, build_depth_net
from ltmvo.nn.pose_net import PairPoseNet, RecurrentPoseNet, build_pose_net

__all__ = ["SnippetOutputs", "VOModel"]


@dataclass
class SnippetOutputs:
    """What :meth:`VOModel.forward` returns for a snippet of N frames.

    Attributes:
        disps: per scale s = 0..3, ``[B, N, 1, H/2^s, W/2^s]`` sigmoid disparities.
        depth_features: DEnc of every frame, ``[B, N, Cd, H/32, W/32]``.
        poses: the pose net's dict (``"rel"``, ``"rel_vec"`` and, two-layer, ``"abs"``, ``"abs_vec"``,
            ``"memory_weights"``).
    """

    disps: list[torch.Tensor]
    depth_features: torch.Tensor
    poses: dict[str, torch.Tensor]


class VOModel(nn.Module):
    """Depth net + pose net of one variant (baseline, one-layer or two-layer).

    Args:
        depth_net: the single-image depth network (its encoder is DEnc).
        pose_net: a :class:`PairPoseNet` or :class:`RecurrentPoseNet`.
        config: the :class:`ModelConfig` they were built from (kept for checkpoints).
    """

    def __init__(self, depth_net: DepthNet, pose_net: PairPoseNet | RecurrentPoseNet, config: ModelConfig) -> None:
        super().__init__()
        self.depth_net = depth_net
        self.pose_net = pose_net
        self.config = config

    @classmethod
    def from_config(cls, config: ModelConfig) -> VOModel:
        """Build fresh (randomly initialised) networks for ``config``."""
        return cls(build_depth_net(config), build_pose_net(config), config)

    @property
    def has_second_layer(self) -> bool:
        """True for the two-layer variants (which predict T^_{0->t})."""
        return isinstance(self.pose_net, RecurrentPoseNet) and self.pose_net.second is not None

    def depth(self, images: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Disparities and DEnc features of a batch of sequences of images.

        Args:
            images: ``[B, N, 3, H, W]`` in [0, 1].

        Returns:
            ``(disps, depth_features)``: per scale ``[B, N, 1, h_s, w_s]``, and ``[B, N, Cd, H/32, W/32]``.
        """
        check_shape(images, ["B", "N", 3, "H", "W"], "images")
        b, n = images.shape[:2]
        # Contiguous NCHW: channels-last views (a permuted HWC batch) made torch 2.13's CPU conv
        # backward crash intermittently.
        disps, features = self.depth_net(images.flatten(0, 1).contiguous())
        return [d.unflatten(0, (b, n)) for d in disps], features[-1].unflatten(0, (b, n))

    def forward(self, frames: torch.Tensor) -> SnippetOutputs:
        """Depth of every frame and the poses of the snippet (recurrent states start at zero).

        Args:
            frames: ``[B, N, 3, H, W]`` network inputs in [0, 1] (possibly colour-augmented).

        Returns:
            :class:`SnippetOutputs`.
        """
        frames = frames.contiguous()
        disps, depth_features = self.depth(frames)
        uses_depth = isinstance(self.pose_net, RecurrentPoseNet) and self.pose_net.uses_depth
        poses = self.pose_net(frames, depth_features if uses_depth else None)
        return SnippetOutputs(disps, depth_features, poses)
