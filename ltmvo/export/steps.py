"""The streaming step of each pose net as an ``nn.Module`` of tensors only, for ONNX and TorchScript.

:meth:`PairPoseNet.step` and :meth:`RecurrentPoseNet.step` carry dataclasses, optional states and
a Python memory buffer. The modules here compute the same poses from plain tensors: every input
and output has a fixed shape (batch 1, the model's image size), and the control flow does not
depend on the frame index, so the traced graph is the step for every frame.

Inputs, in :attr:`StreamingStep.inputs` order (shapes at batch 1; h x w: PEnc's grid, H/64 x W/64;
hd x wd: DEnc's, H/32 x W/32):

- ``frame``: I_t, ``[1, 3, H, W]`` in [0, 1]; ``previous``: I_{t-1}, the same shape.
- two-layer with PEnc(I_a, I_t) fused: ``anchor``: I_a, the window's first frame.
- two-layer with DEnc fused: ``anchor_depth_features``: DEnc's deepest feature map of I_a,
  ``[1, Cd, hd, wd]`` (not a depth map: the depth decoder is not part of the step).
- the recurrent state (:attr:`StreamingStep.state`, zero at the start of a stream unless said):
  ``first_h``, ``first_c`` (layer 1, ``[1, C1, h, w]``); two-layer: ``second_h``, ``second_c``
  (``[1, C2, h, w]``); with memory, ``memory`` ``[1, S, C1, h, w]`` (slots oldest first, the
  newest last) with ``memory_mask`` ``[1, S]`` (1 where a slot holds a state, 0 where it is empty);
  with a residual second layer (``second_layer_residual``), ``chain`` ``[1, 4, 4]``, the first
  layer's poses chained since the anchor, T^_{a->t-1} (the identity at the anchor, and again at
  each re-anchoring).

Outputs, in :attr:`StreamingStep.outputs` order: ``rel_vec`` ``[1, 6]`` (T^_{t-1->t}); two-layer:
``abs_vec`` ``[1, 6]`` (T^_{a->t}); with DEnc fused: ``depth_features``, DEnc's deepest feature
map of I_t (the next anchor's ``anchor_depth_features`` when the window moves on); then
``NAME_next`` for every state tensor NAME.
6-vectors are (rx, ry, rz, tx, ty, tz), T_{a->b} mapping camera-a points into camera b.

A state tensor is declared once, in :meth:`StreamingStep.state`, with its shape and what
re-anchoring does to it (:class:`StateTensor`); a variant that carries one more tensor adds it
there and computes its ``_next`` value in ``forward``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ltmvo.geometry import se3
from ltmvo.nn.pose_net import PairPoseNet, RecurrentPoseNet
from ltmvo.nn.resnet import fold_batchnorm
from ltmvo.nn.vo_model import VOModel

__all__ = [
    "ANCHOR_DEPTH_FEATURES",
    "DEPTH_FEATURES",
    "PairStep",
    "RecurrentStep",
    "StateTensor",
    "StreamingStep",
    "build_step",
    "initial_value",
    "input_names",
    "masked_memory_readout",
    "output_names",
]

#: DEnc's deepest feature map of I_t, an output; of the anchor I_a, an input (two-layer nets that fuse DEnc)
DEPTH_FEATURES = "depth_features"
ANCHOR_DEPTH_FEATURES = "anchor_depth_features"
#: the memory readout's floor of the norms, as :func:`ltmvo.nn.memory.memory_readout`'s default
_COSINE_EPS = 1e-8


@dataclass(frozen=True)
class StateTensor:
    """One tensor the step carries from frame to frame.

    Attributes:
        name: the input's name; the step returns its new value as ``name + "_next"``.
        shape: at batch 1.
        initial: its value at the start of a stream: ``"zeros"``, or ``"identity"`` (4x4 identity
            matrices, for a ``[..., 4, 4]`` transform).
        on_reanchor: ``"keep"`` (carried across windows, as the cells and the memory are) or
            ``"reset"`` (back to its initial value when the window moves on).
    """

    name: str
    shape: tuple[int, ...]
    initial: Literal["zeros", "identity"] = "zeros"
    on_reanchor: Literal["keep", "reset"] = "keep"

    def to_dict(self) -> dict[str, object]:
        return {**asdict(self), "shape": list(self.shape)}


def initial_value(spec: Mapping[str, Any]) -> np.ndarray:
    """float32 initial value of a state tensor, from its :meth:`StateTensor.to_dict`."""
    value = np.zeros(spec["shape"], np.float32)
    if spec.get("initial", "zeros") == "identity":
        value[...] = np.eye(value.shape[-1], dtype=np.float32)
    return value


class StreamingStep(nn.Module):
    """Base of the exported steps: a model's step with its inputs and outputs named.

    Attributes:
        variant: ``"baseline"``, ``"one_layer"`` or ``"two_layer"`` (the model config's).
        image_size: ``(H, W)`` of ``frame``.
    """

    variant: str

    def __init__(self, image_size: tuple[int, int]) -> None:
        super().__init__()
        self.image_size = (int(image_size[0]), int(image_size[1]))

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return (1, 3, *self.image_size)

    @property
    def frames(self) -> tuple[str, ...]:
        """The frame inputs: ``("frame", "previous")``, plus ``"anchor"`` where the step reads I_a."""
        return ("frame", "previous")

    @property
    def extra_inputs(self) -> tuple[StateTensor, ...]:
        """Inputs after the frames that the runner sets, not the step (``anchor_depth_features``)."""
        return ()

    @property
    def state(self) -> tuple[StateTensor, ...]:
        """The recurrent state, in input order after :attr:`frames` and :attr:`extra_inputs`."""
        return ()

    @property
    def vectors(self) -> tuple[str, ...]:
        """The 6-vector outputs."""
        return ("rel_vec",)

    @property
    def extra_outputs(self) -> tuple[str, ...]:
        """Outputs between the vectors and the state (``depth_features``)."""
        return ()

    @property
    def inputs(self) -> tuple[str, ...]:
        return input_names(self.signature())

    @property
    def outputs(self) -> tuple[str, ...]:
        return output_names(self.signature())

    def example_inputs(self) -> tuple[torch.Tensor, ...]:
        """Inputs of the right shapes (random frames, initial state), for tracing."""
        frames = [torch.rand(self.frame_shape) for _ in self.frames]
        rest = [torch.from_numpy(initial_value(s.to_dict())) for s in (*self.extra_inputs, *self.state)]
        return (*frames, *rest)

    def signature(self) -> dict[str, object]:
        """What a runner needs besides the graph (stored in the exported file), JSON-ready."""
        return {
            "variant": self.variant,
            "image_size": list(self.image_size),
            "frames": list(self.frames),
            "extra_inputs": [s.to_dict() for s in self.extra_inputs],
            "state": [s.to_dict() for s in self.state],
            "vectors": list(self.vectors),
            "extra_outputs": list(self.extra_outputs),
        }


class PairStep(StreamingStep):
    """The baseline's step: ``(frame, previous) -> rel_vec`` (see :meth:`PairPoseNet.pair`)."""

    variant = "baseline"

    def __init__(self, pose_net: PairPoseNet, image_size: tuple[int, int]) -> None:
        super().__init__(image_size)
        self.pose_net = pose_net

    def forward(self, frame: torch.Tensor, previous: torch.Tensor) -> tuple[torch.Tensor]:
        return (self.pose_net.pair(previous, frame),)


class RecurrentStep(StreamingStep):
    """The one- and two-layer nets' step, as :meth:`RecurrentPoseNet.step` computes it.

    Two-layer with PEnc(I_a, I_t) fused: both pairs (I_{t-1}, I_t) and (I_a, I_t) are encoded as
    one batch at every frame; at the first frame of a window I_a = I_{t-1}, where the eager step
    encodes the one pair and uses it twice, which gives the same feature.

    Args:
        pose_net: the net; its layers are used as they are (not copied).
        depth_encoder: DEnc with batch norm folded (:func:`fold_batchnorm`), where the second layer
            fuses DEnc; else None.
        image_size: ``(H, W)``.
    """

    def __init__(
        self, pose_net: RecurrentPoseNet, depth_encoder: nn.Module | None, image_size: tuple[int, int]
    ) -> None:
        super().__init__(image_size)
        self.pose_net = pose_net
        self.depth_encoder = depth_encoder
        self.variant = "one_layer" if pose_net.second is None else "two_layer"
        with torch.no_grad():  # the grids and channels of every map, from one trace of the shapes
            frame = torch.zeros(self.frame_shape)
            feature = pose_net.encoder(frame, frame)
            self._grid = tuple(feature.shape[-2:])
            self._depth_shape = None if depth_encoder is None else tuple(depth_encoder(frame)[-1].shape)

    @property
    def _second(self):  # noqa: ANN202
        return self.pose_net.second

    @property
    def frames(self) -> tuple[str, ...]:
        reads_anchor = self._second is not None and self._second.use_pose_features
        return ("frame", "previous", "anchor") if reads_anchor else ("frame", "previous")

    @property
    def extra_inputs(self) -> tuple[StateTensor, ...]:
        return () if self._depth_shape is None else (StateTensor(ANCHOR_DEPTH_FEATURES, self._depth_shape),)

    @property
    def state(self) -> tuple[StateTensor, ...]:
        first = self.pose_net.first.lstm.hidden_channels
        specs = [StateTensor("first_h", (1, first, *self._grid)), StateTensor("first_c", (1, first, *self._grid))]
        second = self._second
        if second is not None:
            hidden = (1, second.lstm.hidden_channels, *self._grid)
            specs += [StateTensor("second_h", hidden), StateTensor("second_c", hidden)]
            if second.use_memory:
                slots = second.memory_capacity
                specs += [
                    StateTensor("memory", (1, slots, first, *self._grid)),
                    StateTensor("memory_mask", (1, slots)),
                ]
            if second.residual:  # the first layer's poses chained since the anchor, T^_{a->t}
                specs.append(StateTensor("chain", (1, 4, 4), initial="identity", on_reanchor="reset"))
        return tuple(specs)

    @property
    def vectors(self) -> tuple[str, ...]:
        return ("rel_vec",) if self._second is None else ("rel_vec", "abs_vec")

    @property
    def extra_outputs(self) -> tuple[str, ...]:
        return () if self._depth_shape is None else (DEPTH_FEATURES,)

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """One frame: inputs and outputs as the module docstring lists them."""
        x = dict(zip(self.inputs, tensors, strict=True))
        frame, previous = x["frame"], x["previous"]
        pose_net, second = self.pose_net, self._second
        if "anchor" in x:
            # one batch of two pairs: at batch 1 on a CPU small convolutions take a slower path
            feats = pose_net.encoder(torch.cat([previous, x["anchor"]]), torch.cat([frame, frame]))
            rel_feat, pair_feat = feats[:1], feats[1:]
        else:
            rel_feat = pair_feat = pose_net.encoder(previous, frame)
        rel_vec, (first_h, first_c) = pose_net.first.step(rel_feat, (x["first_h"], x["first_c"]))
        if second is None:
            return rel_vec, first_h, first_c
        parts = [pair_feat] if second.use_pose_features else []
        depth = None
        if self.depth_encoder is not None:
            depth = self.depth_encoder(frame)[-1]
            # DEnc's grid (H/32) is finer than PEnc's (H/64): averaged onto PEnc's cells
            parts += [F.adaptive_avg_pool2d(d, self._grid) for d in (x[ANCHOR_DEPTH_FEATURES], depth)]
        new_memory = ()
        if second.use_memory:
            query = first_h if second.memory_query == "current_first_layer" else x["second_h"]
            memory = torch.cat([x["memory"][:, 1:], first_h.unsqueeze(1)], dim=1)
            mask = torch.cat([x["memory_mask"][:, 1:], torch.ones_like(x["memory_mask"][:, :1])], dim=1)
            readout = masked_memory_readout(query, memory, mask, second.memory_temperature)
            new_memory = (memory, mask)
        else:
            readout = first_h
        fused = second.fuse(torch.cat([*parts, readout], dim=1))
        out, (second_h, second_c) = second.lstm(fused, (x["second_h"], x["second_c"]))
        abs_vec, chain = second.head(out), ()
        if second.residual:
            # g2 corrects the chained first-layer poses: T^_{a->t} = exp(g2) T^_{t-1->t} ... T^_{a->a+1}
            chain = se3.from_vec(rel_vec) @ x["chain"]
            abs_vec, chain = se3.to_vec(se3.from_vec(abs_vec) @ chain), (chain,)
        extra = () if depth is None else (depth,)
        return rel_vec, abs_vec, *extra, first_h, first_c, second_h, second_c, *new_memory, *chain


def input_names(signature: Mapping[str, Any]) -> tuple[str, ...]:
    """The step's inputs in order, from its :meth:`StreamingStep.signature`."""
    tensors = (*signature["extra_inputs"], *signature["state"])
    return (*signature["frames"], *(s["name"] for s in tensors))


def output_names(signature: Mapping[str, Any]) -> tuple[str, ...]:
    """The step's outputs in order, from its :meth:`StreamingStep.signature`."""
    state = (f"{s['name']}_next" for s in signature["state"])
    return (*signature["vectors"], *signature["extra_outputs"], *state)


def masked_memory_readout(
    query: torch.Tensor, slots: torch.Tensor, mask: torch.Tensor, temperature: float
) -> torch.Tensor:
    """:func:`ltmvo.nn.memory.memory_readout` over the filled slots of a fixed-size buffer.

    Args:
        query: ``[1, C, h, w]``.
        slots: ``[1, S, C, h, w]``.
        mask: ``[1, S]``, 1 for a filled slot; at least one is filled.
        temperature: divides the cosines before the softmax.

    Returns:
        ``[1, C, h, w]``: sum_i w_i slot_i, w the softmax of the cosines over the filled slots.
    """
    cos = F.cosine_similarity(slots.flatten(2), query.flatten(1).unsqueeze(1), dim=2, eps=_COSINE_EPS)
    # an empty slot gets weight exp(-inf) = 0, which leaves the softmax over the filled ones
    logits = torch.where(mask > 0.5, cos / temperature, torch.full_like(cos, float("-inf")))
    weights = torch.softmax(logits, dim=1)
    return (weights[:, :, None, None, None] * slots).sum(dim=1)


def build_step(model: VOModel, image_size: tuple[int, int]) -> StreamingStep:
    """The exported step of ``model`` (put in eval mode) at ``image_size`` ``(H, W)``."""
    model.eval()
    pose_net = model.pose_net
    if isinstance(pose_net, PairPoseNet):
        return PairStep(pose_net, image_size).eval()
    depth = fold_batchnorm(model.depth_net.encoder) if pose_net.uses_depth else None
    return RecurrentStep(pose_net, depth, image_size).eval()
