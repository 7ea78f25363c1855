"""Pose networks: the pair baseline and the one-/two-layer recurrent nets (Zou et al., Sec. 3.2).

Poses follow ltmvo's convention: T_{a->b} maps points of camera a into camera b. A network's raw
output is a 6-vector (axis-angle, translation) scaled by 0.01, turned into a 4x4 transform by
:func:`ltmvo.geometry.se3.from_vec`.

Recurrent net, for t = 1 .. N-1 of a snippet I_0 .. I_{N-1} (PEnc: FlowNet-S, DEnc: depth encoder):

    layer 1:  O_t, H_t = ConvLSTM(reduce(PEnc(I_{t-1}, I_t)), H_{t-1});  T^_{t-1->t} = g1(GAP(O_t)) * 0.01
    memory:   write H_t; M_t = sum_i softmax_i(cos(q, H_i)) H_i  (q = H_{t-1,abs} or H_t)
    layer 2:  O_abs, H_abs = ConvLSTM(fuse[PEnc(I_0, I_t), DEnc(I_0), DEnc(I_t), M_t], H_{t-1,abs})
              T^_{0->t} = g2(GAP(O_abs)) * 0.01

Ablations drop PEnc(I_0, I_t) or the DEnc maps from ``fuse``; without memory M_t = H_t.

Every convolution, the encoder's and the layers' after it, starts from FlowNetPytorch's
initialisation (:func:`ltmvo.nn.flownet.flownet_init_`).

Layer 1, layer 2 and the pose head live in :mod:`ltmvo.nn.recurrent_layers` (re-exported here);
this module assembles them with PEnc into :class:`RecurrentPoseNet`, holds the :class:`PairPoseNet`
baseline, the streaming states and :func:`build_pose_net`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import torch
from torch import nn

from ltmvo.config.schema import MemoryQuery
from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry import se3
from ltmvo.nn.convlstm import LSTMState
from ltmvo.nn.flownet import FlowNetSEncoder, flownet_init_
from ltmvo.nn.recurrent_layers import (
    FirstLayer,
    SecondLayer,
    SecondLayerInputs,
    SecondLayerState,
    output_scale,
    pose_outputs,
)
from ltmvo.nn.resnet import scaled_channels

if TYPE_CHECKING:
    from ltmvo.config import ModelConfig

__all__ = [
    "PairPoseNet",
    "RecurrentPoseNet",
    "RecurrentState",
    "PairState",
    "build_pose_net",
]


def _check_frames(frames: torch.Tensor) -> None:
    check_shape(frames, ["B", "N", 3, "H", "W"], "frames")
    if frames.shape[1] < 2:
        raise ShapeError(f"frames: expected N >= 2 frames, got {frames.shape[1]}")


@dataclass(frozen=True)
class PairState:
    """Streaming state of :class:`PairPoseNet`: the last frame seen, ``[B, 3, H, W]``."""

    previous: torch.Tensor


class PairPoseNet(nn.Module):
    """The baseline: T^_{t-1->t} from PEnc(I_{t-1}, I_t) and a conv head (Monodepth2's pose decoder).

    Args:
        width: channel multiplier of encoder and head.
        head_channels: channels of the head at width 1.0.
    """

    def __init__(self, width: float = 1.0, head_channels: int = 256) -> None:
        super().__init__()
        self.register_buffer("scale", output_scale(), persistent=False)
        self.encoder = FlowNetSEncoder(width)
        c = scaled_channels(head_channels, width)
        self.head = nn.Sequential(
            nn.Conv2d(self.encoder.out_channels, c, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, 6, 1),
        )
        flownet_init_(self.head)  # see flownet_init_: PyTorch's default init left the output constant

    def pair(self, earlier: torch.Tensor, later: torch.Tensor) -> torch.Tensor:
        """6-vector of T^_{earlier->later}: ``[B, 3, H, W] x 2 -> [B, 6]``."""
        return self.head(self.encoder(earlier, later)).mean(dim=(2, 3)) * self.scale

    def forward(self, frames: torch.Tensor, depth_features: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Relative poses of a snippet.

        Args:
            frames: ``[B, N, 3, H, W]`` in [0, 1].
            depth_features: ignored (accepted so every pose net is called alike).

        Returns:
            ``{"rel": [B, N-1, 4, 4], "rel_vec": [B, N-1, 6]}``, entry t-1 being T^_{t-1->t}.
        """
        _check_frames(frames)
        b, n = frames.shape[:2]
        vec = self.pair(frames[:, :-1].flatten(0, 1), frames[:, 1:].flatten(0, 1))
        return pose_outputs(vec.view(b, n - 1, 6), "rel")

    def init_state(self, frame: torch.Tensor, depth_feature: torch.Tensor | None = None) -> PairState:
        """Start streaming at ``frame`` (``[B, 3, H, W]``); ``depth_feature`` is ignored."""
        check_shape(frame, ["B", 3, "H", "W"], "frame")
        return PairState(frame)

    def step(
        self,
        frame: torch.Tensor,
        state: PairState,
        depth_feature: torch.Tensor | None = None,
        *,
        matrices: bool = True,
    ) -> tuple[dict[str, torch.Tensor], PairState]:
        """T^_{t-1->t} for the next frame: ``({"rel": [B, 4, 4], "rel_vec": [B, 6]}, state)``.

        ``matrices=False`` leaves out ``"rel"``, for a caller that converts on the host.
        """
        vec = self.pair(state.previous, frame)
        return (pose_outputs(vec, "rel") if matrices else {"rel_vec": vec}), PairState(frame)


@dataclass(frozen=True)
class RecurrentState:
    """Streaming state of :class:`RecurrentPoseNet`.

    Attributes:
        t: index of the last frame seen, counted from the anchor (0 right after ``init_state``).
        anchor: I_0, ``[B, 3, H, W]``.
        previous: I_t, the last frame seen, ``[B, 3, H, W]``.
        anchor_depth: DEnc(I_0) or None.
        previous_depth: DEnc(I_t) or None (becomes the anchor's on :meth:`RecurrentPoseNet.reanchor`).
        first: layer-1 ``(h, c)``, None before the first step.
        second: layer-2 state, None for a one-layer net.
    """

    t: int
    anchor: torch.Tensor
    previous: torch.Tensor
    anchor_depth: torch.Tensor | None
    previous_depth: torch.Tensor | None
    first: LSTMState | None
    second: SecondLayerState | None


class RecurrentPoseNet(nn.Module):
    """One- or two-layer ConvLSTM pose net (see the module docstring for the equations).

    Channel counts are given at width 1.0 and multiplied by ``width`` (like the encoders').

    Args:
        layers: 1 (relative poses only) or 2 (also T^_{0->t} from the second layer).
        width: channel multiplier.
        use_memory, use_pose_features, use_depth_features, memory_query, memory_capacity,
            memory_temperature: second-layer options, see :class:`SecondLayer`.
        depth_channels: channels of the DEnc maps passed in (default: ResNet-18's 512 * width).
        reduce_channels: 1x1 reduction of PEnc before layer 1.
        hidden_channels: layer-1 hidden channels.
        second_hidden_channels: layer-2 hidden channels.
        fusion_channels: output of layer 2's fusion conv.
        kernel_size: ConvLSTM kernels.
        first_layer_skip: g1 also reads the reduced PEnc feature (see :class:`FirstLayer`).
        second_layer_residual: g2 corrects the first layer's chained poses (see :class:`SecondLayer`).
        second_layer_input_gradient: False passes the second layer its inputs as constants, so that
            its losses train it alone (:attr:`ltmvo.config.ModelConfig.second_layer_input_gradient`).
    """

    def __init__(
        self,
        layers: int = 2,
        width: float = 1.0,
        *,
        use_memory: bool = True,
        use_pose_features: bool = True,
        use_depth_features: bool = True,
        memory_query: MemoryQuery = "prev_second_layer",
        memory_capacity: int = 7,
        memory_temperature: float = 1.0,
        depth_channels: int | None = None,
        reduce_channels: int = 256,
        hidden_channels: int = 256,
        second_hidden_channels: int = 256,
        fusion_channels: int = 256,
        kernel_size: int = 3,
        first_layer_skip: bool = False,
        second_layer_residual: bool = False,
        second_layer_input_gradient: bool = True,
    ) -> None:
        super().__init__()
        if layers not in (1, 2):
            raise ValueError(f"layers: expected 1 or 2, got {layers}")
        self.layers = layers
        self.second_layer_input_gradient = second_layer_input_gradient
        self.encoder = FlowNetSEncoder(width)
        hidden = scaled_channels(hidden_channels, width)
        self.first = FirstLayer(
            self.encoder.out_channels,
            scaled_channels(reduce_channels, width),
            hidden,
            kernel_size,
            skip=first_layer_skip,
        )
        self.second: SecondLayer | None = None
        if layers == 2:
            self.second = SecondLayer(
                hidden,
                self.encoder.out_channels,
                depth_channels if depth_channels is not None else scaled_channels(512, width),
                scaled_channels(fusion_channels, width),
                scaled_channels(second_hidden_channels, width),
                kernel_size,
                use_memory=use_memory,
                use_pose_features=use_pose_features,
                use_depth_features=use_depth_features,
                memory_query=memory_query,
                memory_capacity=memory_capacity,
                memory_temperature=memory_temperature,
                residual=second_layer_residual,
            )
        # every convolution as the encoder's (see flownet_init_); the linear pose heads keep PyTorch's
        flownet_init_(self.first)
        if self.second is not None:
            flownet_init_(self.second)

    @property
    def uses_depth(self) -> bool:
        """Whether ``depth_features`` must be given."""
        return self.second is not None and self.second.use_depth_features

    def forward(self, frames: torch.Tensor, depth_features: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Poses of a snippet, from zero recurrent states.

        Args:
            frames: ``[B, N, 3, H, W]`` in [0, 1].
            depth_features: DEnc's last map of every frame, ``[B, N, Cd, hd, wd]`` (required iff
                :attr:`uses_depth`); pooled onto PEnc's grid inside.

        Returns:
            ``"rel"`` ``[B, N-1, 4, 4]`` and ``"rel_vec"`` ``[B, N-1, 6]`` (entry t-1: T^_{t-1->t}); with
            two layers also ``"abs"``, ``"abs_vec"`` (entry t-1: T^_{0->t}) and, with memory,
            ``"memory_weights"`` ``[B, N-1, memory_capacity]`` (see :meth:`SecondLayer.forward_sequence`).
        """
        rel_vec, inputs = self._first_pass(frames, depth_features)
        out = pose_outputs(rel_vec, "rel")
        if self.second is not None:
            out.update(self.second.forward_sequence(inputs)[0])
        return out

    def second_layer_inputs(
        self, frames: torch.Tensor, depth_features: torch.Tensor | None = None
    ) -> SecondLayerInputs:
        """Run PEnc and layer 1 over a snippet and return what layer 2 reads (for a stage-2 cache).

        ``self.second.forward_sequence(self.second_layer_inputs(frames, d))`` equals the ``"abs"``
        outputs of ``self(frames, d)``.
        """
        if self.second is None:
            raise ValueError("second_layer_inputs: this is a one-layer net")
        return self._first_pass(frames, depth_features)[1]

    def _first_pass(
        self, frames: torch.Tensor, depth_features: torch.Tensor | None
    ) -> tuple[torch.Tensor, SecondLayerInputs | None]:
        _check_frames(frames)
        b, n = frames.shape[:2]
        earlier, later = frames[:, :-1], frames[:, 1:]
        want_abs = self.second is not None and self.second.use_pose_features and n > 2
        if want_abs:
            # PEnc(I_0, I_1) is the first relative pair; the other anchor pairs join one batch
            earlier = torch.cat([earlier, frames[:, :1].expand(-1, n - 2, -1, -1, -1)], dim=1)
            later = torch.cat([later, frames[:, 2:]], dim=1)
        feats = self.encoder(earlier.flatten(0, 1), later.flatten(0, 1))
        feats = feats.view(b, -1, *feats.shape[1:])
        rel_vec, hidden, _ = self.first.forward_sequence(feats[:, : n - 1])
        if self.second is None:
            return rel_vec, None
        pose = None
        if self.second.use_pose_features:
            pose = torch.cat([feats[:, :1], feats[:, n - 1 :]], dim=1)
        anchor_depth = current_depth = None
        if self.second.use_depth_features:
            if depth_features is None:
                raise ValueError("depth_features: required by this pose net (use_depth_features=True), got None")
            check_shape(depth_features, [b, n, self.second.depth_channels, "hd", "wd"], "depth_features")
            anchor_depth, current_depth = depth_features[:, 0], depth_features[:, 1:]
        first_rel = rel_vec if self.second.residual else None
        inputs = SecondLayerInputs(hidden, pose, anchor_depth, current_depth, first_rel)
        return rel_vec, inputs if self.second_layer_input_gradient else inputs.detached()

    def init_state(self, frame: torch.Tensor, depth_feature: torch.Tensor | None = None) -> RecurrentState:
        """Start streaming with ``frame`` (``[B, 3, H, W]``) as I_0; ``depth_feature``: DEnc(I_0)."""
        check_shape(frame, ["B", 3, "H", "W"], "frame")
        self._need_depth(depth_feature)
        second = None if self.second is None else self.second.init_state()
        return RecurrentState(0, frame, frame, depth_feature, depth_feature, None, second)

    def step(
        self,
        frame: torch.Tensor,
        state: RecurrentState,
        depth_feature: torch.Tensor | None = None,
        *,
        matrices: bool = True,
    ) -> tuple[dict[str, torch.Tensor], RecurrentState]:
        """Advance by one frame, encoding only its pairs (with I_{t-1} and with I_0).

        Args:
            frame: I_t, ``[B, 3, H, W]``.
            state: from :meth:`init_state`, :meth:`step` or :meth:`reanchor`.
            depth_feature: DEnc(I_t), ``[B, Cd, hd, wd]`` (required iff :attr:`uses_depth`).
            matrices: False leaves out ``"rel"`` and ``"abs"`` (only the 6-vectors), for a caller
                that converts on the host (:mod:`ltmvo.geometry.se3_numpy`).

        Returns:
            ``(outputs, state)``: ``"rel"`` ``[B, 4, 4]``, ``"rel_vec"`` ``[B, 6]`` (T^_{t-1->t}); with two
            layers ``"abs"``, ``"abs_vec"`` (T^_{0->t}) and, with memory, ``"memory_weights"`` ``[B, S]``.
        """
        self._need_depth(depth_feature)
        t = state.t + 1
        both_pairs = self.second is not None and self.second.use_pose_features and t > 1
        if both_pairs:
            # (I_{t-1}, I_t) and (I_0, I_t) as one batch: half the encoder calls, and at batch 1 on a
            # CPU small convolutions take a slow path that a batch of 2 avoids
            batch = frame.shape[0]
            feats = self.encoder(torch.cat([state.previous, state.anchor]), torch.cat([frame, frame]))
            rel_feat, pair_feat = feats[:batch], feats[batch:]
        else:
            rel_feat = self.encoder(state.previous, frame)
        rel_vec, first = self.first.step(rel_feat, state.first)
        second = state.second
        if self.second is None:
            out = pose_outputs(rel_vec, "rel") if matrices else {"rel_vec": rel_vec}
        else:
            abs_feat = None
            if self.second.use_pose_features:
                abs_feat = pair_feat if both_pairs else rel_feat
            abs_vec, weights, second = self.second.step(
                first[0],
                state.second,
                pose_feature=abs_feat,
                depth_anchor=state.anchor_depth,
                depth_current=depth_feature,
                first_rel_vec=rel_vec if self.second.residual else None,
            )
            out = {"rel_vec": rel_vec, "abs_vec": abs_vec}
            if matrices:
                # both 6-vectors in one call: per frame, the rotation conversion costs as much as a
                # small convolution
                rel, abs_ = se3.from_vec(torch.stack([rel_vec, abs_vec])).unbind(0)
                out.update(rel=rel, abs=abs_)
            if weights is not None:
                out["memory_weights"] = weights
        return out, RecurrentState(t, state.anchor, frame, state.anchor_depth, depth_feature, first, second)

    def reanchor(self, state: RecurrentState) -> RecurrentState:
        """Make the last frame seen the new I_0 (the next snippet shares it), keeping recurrent states
        and memory, as stage 2 chains snippets."""
        second = None if state.second is None else SecondLayer.reanchored(state.second)
        return replace(state, t=0, anchor=state.previous, anchor_depth=state.previous_depth, second=second)

    def _need_depth(self, depth_feature: torch.Tensor | None) -> None:
        if self.uses_depth and depth_feature is None:
            raise ValueError("depth_feature: required by this pose net (use_depth_features=True), got None")


def build_pose_net(cfg: ModelConfig) -> PairPoseNet | RecurrentPoseNet:
    """The pose network a :class:`~ltmvo.config.ModelConfig` describes."""
    if cfg.pose_net == "baseline":
        return PairPoseNet(cfg.channel_scale, cfg.reduce_channels)
    return RecurrentPoseNet(
        1 if cfg.pose_net == "one_layer" else 2,
        cfg.channel_scale,
        use_memory=cfg.use_memory,
        use_pose_features=cfg.use_pose_features,
        use_depth_features=cfg.use_depth_features,
        memory_query=cfg.memory_query,
        memory_capacity=cfg.memory_capacity,
        memory_temperature=cfg.memory_temperature,
        depth_channels=scaled_channels(512, cfg.depth_net_channel_scale),
        reduce_channels=cfg.reduce_channels,
        hidden_channels=cfg.hidden_channels,
        second_hidden_channels=cfg.second_hidden_channels,
        fusion_channels=cfg.fusion_channels,
        kernel_size=cfg.kernel_size,
        first_layer_skip=cfg.first_layer_skip,
        second_layer_residual=cfg.second_layer_residual,
        second_layer_input_gradient=cfg.second_layer_input_gradient,
    )
