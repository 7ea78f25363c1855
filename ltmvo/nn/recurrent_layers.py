"""The recurrent pose net's layers: the pose head g, layer 1 and layer 2 (Zou et al., Sec. 3.2).

:class:`FirstLayer` (1x1 reduction of PEnc(I_{t-1}, I_t), ConvLSTM, g1 -> T^_{t-1->t}) and
:class:`SecondLayer` (memory readout, fusion, ConvLSTM, g2 -> T^_{0->t}) with its inputs
(:class:`SecondLayerInputs`, what stage 2 caches) and carried state (:class:`SecondLayerState`).
:class:`ltmvo.nn.pose_net.RecurrentPoseNet` assembles them with the encoders; the equations are in
:mod:`ltmvo.nn.pose_net`.

Poses follow ltmvo's convention: T_{a->b} maps points of camera a into camera b. A layer's raw
output is a 6-vector (axis-angle, translation) scaled by 0.01, turned into a 4x4 transform by
:func:`ltmvo.geometry.se3.from_vec`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
import torch.nn.functional as F
from torch import nn

from ltmvo.config.schema import MemoryQuery
from ltmvo.errors import check_shape
from ltmvo.geometry import se3
from ltmvo.nn.convlstm import ConvLSTMCell, LSTMState
from ltmvo.nn.memory import MemoryBuffer

__all__ = [
    "POSE_SCALE",
    "FirstLayer",
    "output_scale",
    "PoseHead",
    "SecondLayer",
    "SecondLayerInputs",
    "SecondLayerState",
    "pose_outputs",
]

POSE_SCALE = 0.01


def pose_outputs(vec: torch.Tensor, key: str) -> dict[str, torch.Tensor]:
    """``{key: se3.from_vec(vec), key + "_vec": vec}`` for 6-vectors ``[..., 6]``."""
    return {key: se3.from_vec(vec), f"{key}_vec": vec}


def output_scale() -> torch.Tensor:
    """The factors of a pose net's raw 6-vector, ``[6]``: 0.01 on the axis-angle and on the
    translation (the paper's, SfMLearner's and Monodepth2's)."""
    return torch.full((6,), POSE_SCALE)


class PoseHead(nn.Module):
    """g: global average pooling, a linear layer to 6 values, times :func:`output_scale`: ``[B, C, h, w] -> [B, 6]``.

    Args:
        channels: C.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.fc = nn.Linear(channels, 6)
        # not persistent: a constant of the architecture, so checkpoints keep their keys
        self.register_buffer("scale", output_scale(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(x.mean(dim=(2, 3))) * self.scale


class FirstLayer(nn.Module):
    """Layer 1: 1x1 reduction (+ReLU) of PEnc(I_{t-1}, I_t), ConvLSTM, g1.

    Args:
        in_channels: PEnc's channels.
        reduce_channels: channels after the 1x1 reduction.
        hidden_channels: ConvLSTM hidden channels.
        kernel_size: ConvLSTM kernel.
        skip: g1 reads GAP(cat(O_t, reduced feature)) instead of GAP(O_t) (a deviation from the paper,
            :attr:`ltmvo.config.ModelConfig.first_layer_skip`); the recurrent state is the same.
    """

    def __init__(
        self,
        in_channels: int,
        reduce_channels: int,
        hidden_channels: int,
        kernel_size: int = 3,
        *,
        skip: bool = False,
    ) -> None:
        super().__init__()
        self.skip = skip
        self.reduce = nn.Sequential(nn.Conv2d(in_channels, reduce_channels, 1), nn.ReLU(inplace=True))
        self.lstm = ConvLSTMCell(reduce_channels, hidden_channels, kernel_size)
        self.head = PoseHead(hidden_channels + (reduce_channels if skip else 0))

    def step(self, feature: torch.Tensor, state: LSTMState | None) -> tuple[torch.Tensor, LSTMState]:
        """``[B, in_channels, h, w]`` -> (6-vector of T^_{t-1->t} ``[B, 6]``, new ``(H_t, C_t)``)."""
        reduced = self.reduce(feature)
        out, state = self.lstm(reduced, state)
        return self.head(torch.cat([out, reduced], dim=1) if self.skip else out), state

    def forward_sequence(
        self, features: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, LSTMState]:
        """Run over ``[B, T, in_channels, h, w]``: (vectors ``[B, T, 6]``, hidden ``[B, T, C1, h, w]``, state).

        :meth:`step` at every t, up to float rounding: the reduction, the input half of the cell's
        gates and g1 run once over all T frames; only the recurrence runs frame by frame.
        """
        batch, steps = features.shape[:2]
        reduced = self.reduce(features.flatten(0, 1))
        x_gates = self.lstm.input_gates(reduced).unflatten(0, (batch, steps))
        hidden = []
        for t in range(steps):
            out, state = self.lstm.advance(x_gates[:, t], state)
            hidden.append(out)
        stacked = torch.stack(hidden, 1)
        head_input = stacked.flatten(0, 1)
        if self.skip:
            head_input = torch.cat([head_input, reduced], dim=1)
        return self.head(head_input).view(batch, steps, 6), stacked, state


@dataclass(frozen=True)
class SecondLayerInputs:
    """Everything the second layer reads for frames t = 1 .. T of a snippet with anchor frame 0.

    These are what stage 2 caches; the second layer needs no image, encoder or first layer.

    Attributes:
        first_hidden: first-layer hidden states H_t, ``[B, T, C1, h, w]`` (h x w: PEnc's grid).
        pose_features: PEnc(I_0, I_t), ``[B, T, Cp, h, w]``; None if the net does not use them.
        depth_anchor: DEnc(I_0), ``[B, Cd, hd, wd]`` (any grid; average-pooled to h x w); None if
            unused.
        depth_current: DEnc(I_t), ``[B, T, Cd, hd, wd]``; None if unused.
        first_rel_vec: the first layer's 6-vectors of T^_{t-1->t}, ``[B, T, 6]``; read only by a
            residual second layer (None otherwise).
    """

    first_hidden: torch.Tensor
    pose_features: torch.Tensor | None = None
    depth_anchor: torch.Tensor | None = None
    depth_current: torch.Tensor | None = None
    first_rel_vec: torch.Tensor | None = None

    def detached(self) -> SecondLayerInputs:
        """The same inputs cut from the graph that made them (no gradient flows back through them)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(self, **{name: value.detach() for name, value in values.items() if value is not None})


@dataclass(frozen=True)
class SecondLayerState:
    """Carried second-layer state: ConvLSTM ``(h, c)`` (None before the first step) and the memory.

    ``chain`` is the first layer's poses chained since the window's anchor, T^_{0->t} ``[B, 4, 4]``
    (None at the anchor), which a residual second layer corrects; a new window starts it afresh
    (:meth:`SecondLayer.reanchored`).
    """

    lstm: LSTMState | None
    memory: MemoryBuffer
    chain: torch.Tensor | None = None


class SecondLayer(nn.Module):
    """Layer 2: memory readout, 3x3 fusion conv (+ReLU), ConvLSTM, g2 -> T^_{0->t}.

    Args:
        first_hidden_channels: C1, channels of the first-layer hidden state (and of M_t).
        pose_channels: Cp, PEnc's channels.
        depth_channels: Cd, channels of the DEnc map.
        fusion_channels: output channels of the fusion conv.
        hidden_channels: ConvLSTM hidden channels (must equal C1 when the query is the previous
            second-layer state, since it is compared with the memory slots).
        kernel_size: ConvLSTM kernel.
        use_memory: read M_t from the memory; False feeds the current H_t instead.
        use_pose_features: fuse PEnc(I_0, I_t).
        use_depth_features: fuse DEnc(I_0) and DEnc(I_t).
        memory_query: ``"prev_second_layer"`` (q = H_{t-1,abs}, zero at the first step, which
            gives uniform weights) or ``"current_first_layer"`` (q = H_t).
        memory_capacity: slots kept (the snippet length).
        memory_temperature: softmax temperature of the readout.
        residual: g2's output corrects the first layer's poses chained over the window,
            T^_{0->t} = exp(g2) T^_{t-1->t} ... T^_{0->1} (a deviation from the paper,
            :attr:`ltmvo.config.ModelConfig.second_layer_residual`), instead of being T^_{0->t}.
            The chained poses are held constant (no gradient reaches the first layer through them).
    """

    def __init__(
        self,
        first_hidden_channels: int,
        pose_channels: int,
        depth_channels: int,
        fusion_channels: int,
        hidden_channels: int,
        kernel_size: int = 3,
        *,
        use_memory: bool = True,
        use_pose_features: bool = True,
        use_depth_features: bool = True,
        memory_query: MemoryQuery = "prev_second_layer",
        memory_capacity: int = 7,
        memory_temperature: float = 1.0,
        residual: bool = False,
    ) -> None:
        super().__init__()
        self.residual = residual
        if memory_query not in ("prev_second_layer", "current_first_layer"):
            raise ValueError(
                f"memory_query: expected 'prev_second_layer' or 'current_first_layer', got {memory_query!r}"
            )
        if use_memory and memory_query == "prev_second_layer" and hidden_channels != first_hidden_channels:
            raise ValueError(
                f"hidden_channels: the query 'prev_second_layer' needs second-layer hidden channels equal "
                f"to the first layer's ({first_hidden_channels}), got {hidden_channels}"
            )
        if memory_capacity < 1:
            raise ValueError(f"memory_capacity: expected >= 1, got {memory_capacity}")
        if memory_temperature <= 0:
            raise ValueError(f"memory_temperature: expected > 0, got {memory_temperature}")
        self.use_memory = use_memory
        self.use_pose_features = use_pose_features
        self.use_depth_features = use_depth_features
        self.memory_query = memory_query
        self.memory_capacity = memory_capacity
        self.memory_temperature = memory_temperature
        self.first_hidden_channels = first_hidden_channels
        self.pose_channels = pose_channels
        self.depth_channels = depth_channels
        fused = first_hidden_channels
        fused += pose_channels if use_pose_features else 0
        fused += 2 * depth_channels if use_depth_features else 0
        self.fuse = nn.Sequential(nn.Conv2d(fused, fusion_channels, 3, padding=1), nn.ReLU(inplace=True))
        self.lstm = ConvLSTMCell(fusion_channels, hidden_channels, kernel_size)
        self.head = PoseHead(hidden_channels)

    def init_state(self) -> SecondLayerState:
        """Zero recurrent state and an empty memory."""
        return SecondLayerState(None, MemoryBuffer(self.memory_capacity))

    @staticmethod
    def reanchored(state: SecondLayerState) -> SecondLayerState:
        """``state`` for a new window: recurrent state and memory kept, the chain restarted."""
        return replace(state, chain=None)

    def step(
        self,
        first_hidden: torch.Tensor,
        state: SecondLayerState,
        *,
        pose_feature: torch.Tensor | None = None,
        depth_anchor: torch.Tensor | None = None,
        depth_current: torch.Tensor | None = None,
        first_rel_vec: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, SecondLayerState]:
        """One frame t (inputs as one time slice of :class:`SecondLayerInputs`).

        Args:
            first_hidden: H_t, ``[B, C1, h, w]``.
            state: from :meth:`init_state` or the previous step.
            pose_feature: PEnc(I_0, I_t), ``[B, Cp, h, w]`` (required iff ``use_pose_features``).
            depth_anchor: DEnc(I_0), ``[B, Cd, hd, wd]`` (required iff ``use_depth_features``).
            depth_current: DEnc(I_t), ``[B, Cd, hd, wd]`` (required iff ``use_depth_features``).
            first_rel_vec: the first layer's 6-vector of T^_{t-1->t}, ``[B, 6]`` (required iff
                ``residual``).

        Returns:
            ``(vec, weights, state)``: the 6-vector of T^_{0->t} ``[B, 6]``, the memory weights over
            the slots, oldest first, ``[B, S]`` (None without memory), and the new state.
        """
        check_shape(first_hidden, ["B", self.first_hidden_channels, "h", "w"], "first_hidden")
        static = self._static_fusion(first_hidden, pose_feature, depth_anchor, depth_current)
        vec, weights, state = self._step(first_hidden, state, static, first_rel_vec)
        if self.residual:
            vec = se3.to_vec(se3.from_vec(vec) @ state.chain)
        return vec, weights, state

    def _static_fusion(
        self,
        first_hidden: torch.Tensor,
        pose_feature: torch.Tensor | None,
        depth_anchor: torch.Tensor | None,
        depth_current: torch.Tensor | None,
    ) -> torch.Tensor | None:
        """The fusion convolution over the inputs that the recurrence does not change, bias included.

        The fusion is linear in ``cat([pose, depth anchor, depth current, readout])`` before its ReLU,
        so this part can run for every frame of a sequence at once (a batch ``B'`` of frames, shapes
        as ``first_hidden`` ``[B', C1, h, w]``); :meth:`_step` adds the readout's part. None when
        nothing but the readout is fused.
        """
        parts = []
        if self.use_pose_features:
            parts.append(self._required(pose_feature, "pose_feature", self.pose_channels, first_hidden))
        if self.use_depth_features:
            for value, name in ((depth_anchor, "depth_anchor"), (depth_current, "depth_current")):
                parts.append(self._required(value, name, self.depth_channels, first_hidden, pool=True))
        if not parts:
            return None
        conv = self.fuse[0]
        static = torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]
        return F.conv2d(static, conv.weight[:, : static.shape[1]], conv.bias, padding=conv.padding)

    def _fused(self, static: torch.Tensor | None, readout: torch.Tensor) -> torch.Tensor:
        """ReLU(fusion conv) from :meth:`_static_fusion`'s part and the memory readout ``[B, C1, h, w]``."""
        conv = self.fuse[0]
        if static is None:
            return F.relu(conv(readout))
        weight = conv.weight[:, conv.in_channels - self.first_hidden_channels :]
        return F.relu(static + F.conv2d(readout, weight, padding=conv.padding))

    def _step(
        self,
        first_hidden: torch.Tensor,
        state: SecondLayerState,
        static: torch.Tensor | None,
        first_rel_vec: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, SecondLayerState]:
        # g2's raw 6-vector (the correction, for a residual layer), weights, and the new state
        memory, weights = state.memory, None
        if self.use_memory:
            memory = memory.write(first_hidden)
            if self.memory_query == "current_first_layer":
                query = first_hidden
            else:
                query = torch.zeros_like(first_hidden) if state.lstm is None else state.lstm[0]
            readout, weights = memory.read(query, temperature=self.memory_temperature)
        else:
            readout = first_hidden
        out, lstm = self.lstm(self._fused(static, readout), state.lstm)
        chain = None
        if self.residual:
            if first_rel_vec is None:
                raise ValueError("first_rel_vec: required by a residual second layer, got None")
            check_shape(first_rel_vec, [first_hidden.shape[0], 6], "first_rel_vec")
            # the chain is a constant to the second layer's losses: through it, L_{A,abs} over up to
            # N-1 frames would train the first layer too, which then learned the motion far less
            # (RESULTS.md); the first layer learns from L_A, as in the paper
            chain = se3.from_vec(first_rel_vec.detach())
            chain = chain if state.chain is None else chain @ state.chain
        return self.head(out), weights, SecondLayerState(lstm, memory, chain)

    def forward_sequence(
        self, inputs: SecondLayerInputs, state: SecondLayerState | None = None
    ) -> tuple[dict[str, torch.Tensor], SecondLayerState]:
        """Run over T frames of one snippet, from ``state`` (fresh when None).

        Returns:
            ``({"abs": [B, T, 4, 4], "abs_vec": [B, T, 6], "memory_weights": [B, T, capacity]},
            state)``; entry t-1 is T^_{0->t}; memory weights (oldest slot first, zero-padded) only
            with memory.
        """
        check_shape(inputs.first_hidden, ["B", "T", self.first_hidden_channels, "h", "w"], "first_hidden")
        state = self.init_state() if state is None else self.reanchored(state)
        if self.residual and inputs.first_rel_vec is None:
            raise ValueError("first_rel_vec: required by a residual second layer, got None")
        batch, steps = inputs.first_hidden.shape[:2]
        # the fusion of the pose and depth features runs once for all T frames
        anchor = inputs.depth_anchor
        if anchor is not None:
            anchor = anchor[:, None].expand(batch, steps, *anchor.shape[1:]).flatten(0, 1)
        static = self._static_fusion(
            inputs.first_hidden.flatten(0, 1),
            None if inputs.pose_features is None else inputs.pose_features.flatten(0, 1),
            anchor,
            None if inputs.depth_current is None else inputs.depth_current.flatten(0, 1),
        )
        if static is not None:
            static = static.unflatten(0, (batch, steps))
        vecs, chains, weights = [], [], []
        for t in range(steps):
            vec, w, state = self._step(
                inputs.first_hidden[:, t],
                state,
                None if static is None else static[:, t],
                None if inputs.first_rel_vec is None else inputs.first_rel_vec[:, t],
            )
            vecs.append(vec)
            chains.append(state.chain)
            if w is not None:
                weights.append(F.pad(w, (0, self.memory_capacity - w.shape[1])))
        if self.residual:
            # the corrected poses as matrices: L_{A,abs} and L_P read these, not a log map of them
            poses = se3.from_vec(torch.stack(vecs, 1)) @ torch.stack(chains, 1)
            out = {"abs": poses, "abs_vec": se3.to_vec(poses)}
        else:
            out = pose_outputs(torch.stack(vecs, 1), "abs")
        if weights:
            out["memory_weights"] = torch.stack(weights, 1)
        return out, state

    @staticmethod
    def _required(
        value: torch.Tensor | None, name: str, channels: int, like: torch.Tensor, *, pool: bool = False
    ) -> torch.Tensor:
        if value is None:
            raise ValueError(f"{name}: required by this second layer (its ablation flag is on), got None")
        if pool:
            check_shape(value, [like.shape[0], channels, "hd", "wd"], name)
            # DEnc's grid (H/32) is finer than PEnc's (H/64): average onto PEnc's cells
            return F.adaptive_avg_pool2d(value, like.shape[-2:])
        check_shape(value, [like.shape[0], channels, *like.shape[-2:]], name)
        return value
