"""Streaming visual odometry: a trained :class:`~ltmvo.nn.vo_model.VOModel` that acts frame by frame.

The agent sees one frame at a time (an environment observation or an image tensor) and answers
T^_{t-1->t}, the motion from the previous frame to the new one, as a 6-vector (axis-angle rx ry rz,
translation tx ty tz; T_{a->b} maps camera-a points into camera b). Each frame costs the same: the
depth encoder runs once on the new frame (only where the pose net reads DEnc; with its batch norms
folded into the convolutions, :func:`ltmvo.nn.resnet.fold_batchnorm`), the pose encoder on its one
or two new pairs, and the recurrent cells advance by one step. Nothing of an earlier frame is run
again.

This module knows no gymnasium: an observation is a plain dict with an ``"image"`` entry, as
``envs.VOSequenceEnv`` returns it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import torch

from ltmvo.checkpoints import load_model
from ltmvo.errors import LtmvoError, ShapeError
from ltmvo.geometry import se3_numpy
from ltmvo.nn.pose_net import PairState, RecurrentPoseNet, RecurrentState
from ltmvo.nn.resnet import ResNetEncoder, fold_batchnorm
from ltmvo.nn.vo_model import VOModel

if TYPE_CHECKING:
    from ltmvo.config import ExperimentConfig

__all__ = ["OnLearnedPose", "StreamingVO"]

Observation = Any  # a dict with "image" [H, W, 3] uint8, an [H, W, 3] uint8 array, a [3, H, W] tensor


class StreamingVO:
    """Frame-by-frame VO with a :class:`VOModel` in eval mode, at constant cost per frame.

    Usage: ``agent.reset(first_observation)``, then ``agent.act(observation)`` for every later frame,
    which returns T^_{t-1->t} for that frame (``envs.VOSequenceEnv`` takes it as its action).

    What each variant answers:

    - baseline (:class:`~ltmvo.nn.pose_net.PairPoseNet`): the pair pose PEnc(I_{t-1}, I_t) -> g.
    - one-layer: the first layer's T^_{t-1->t}; its ConvLSTM state is carried over the whole stream.
    - two-layer: the second layer's absolute poses within the current snippet window, as stage 2
      trains them. With anchor a = a(t) (the window's first frame),
      T^_{t-1->t} = T^_{a->t} (T^_{a->t-1})^{-1}, with T^_{a->a} = I (so the first frame after an
      anchor takes T^_{a->a+1} as it is). Every N - 1 frames (N = ``snippet_length``) the last frame
      seen becomes the new anchor (:meth:`RecurrentPoseNet.reanchor`), so frame t's anchor is
      a(t) = (N-1) ceil(t / (N-1)) - (N-1), the windows sharing their end frames like the snippets
      of a stage-2 long sequence. Both layers' hidden states and the memory are carried on across
      windows and never reset, exactly as stage 2 trains the second layer over 16 chained
      snippets; only the anchor moves. The window keeps the second layer in the range of
      frame offsets it was trained on (1 .. N-1) while the recurrence still sees the whole past.
      The first layer's relative pose is not used by this variant.

    Images: observations whose size differs from the model's input size (``image_size``) are
    resized to it with ``cv2.INTER_AREA`` (the intrinsics are not needed: the pose net reads only
    images, and a relative pose does not change when the image is resized). Frame counting and the
    anchor follow the frames given, whatever their size.

    Args:
        model: the networks; put in eval mode (by :meth:`reset` too, so a model that was set
            back to training in between is evaluated correctly) and moved to ``device``
            (``nn.Module.to`` moves the caller's model in place).
        snippet_length: N, the training snippet length; the two-layer window spans N frames.
        image_size: ``(height, width)`` the model takes; None uses the first frame's size.
        device: where to run; None keeps the model where it is.

    Example:
        >>> from ltmvo.config import ModelConfig
        >>> agent = StreamingVO(VOModel.from_config(ModelConfig(channel_scale=0.0625)), image_size=(64, 64))
        >>> frames = torch.rand(4, 3, 64, 64)
        >>> agent.reset(frames[0])
        >>> agent.act(frames[1]).shape, agent.run(frames).shape
        ((6,), (3, 4, 4))
    """

    def __init__(
        self,
        model: VOModel,
        *,
        snippet_length: int = 7,
        image_size: tuple[int, int] | None = None,
        device: str | torch.device | None = "cpu",
    ) -> None:
        if not isinstance(model, VOModel):
            raise TypeError(f"model: expected a VOModel, got {type(model).__name__}")
        if isinstance(snippet_length, bool) or not isinstance(snippet_length, (int, np.integer)) or snippet_length < 2:
            raise ValueError(f"snippet_length: expected an integer >= 2, got {snippet_length!r}")
        if image_size is not None:
            if len(image_size) != 2 or not all(isinstance(v, (int, np.integer)) and v > 0 for v in image_size):
                raise ValueError(f"image_size: expected (height, width) as positive integers, got {image_size!r}")
            image_size = (int(image_size[0]), int(image_size[1]))
        if device is None:
            first = next(model.parameters(), None)
            device = first.device if first is not None else torch.device("cpu")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.snippet_length = int(snippet_length)
        self._fixed_size = image_size
        self.image_size: tuple[int, int] | None = image_size
        self._state: PairState | RecurrentState | None = None
        self._previous_abs: np.ndarray | None = None  # T^_{a->t-1}, float64 [4, 4]
        self._t = -1  # index of the last frame seen, from the first frame of the stream
        self._depth_encoder: ResNetEncoder | None = None  # DEnc with batch norm folded, from reset

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], device: str | torch.device | None = "cpu") -> StreamingVO:
        """An agent for a saved model (ltmvo or Lightning checkpoint, loaded with ``weights_only``).

        The snippet length and the input size come from the checkpoint's config
        (``config.data.snippet_length``, ``config.data.height`` x ``config.data.width``).
        """
        model, config = load_model(path)
        return cls.from_model_and_config(model, config, device=device)

    @classmethod
    def from_model_and_config(
        cls, model: VOModel, config: ExperimentConfig, *, device: str | torch.device | None = "cpu"
    ) -> StreamingVO:
        """An agent for ``model`` with the snippet length and input size of an experiment config."""
        return cls(
            model,
            snippet_length=config.data.snippet_length,
            image_size=(config.data.height, config.data.width),
            device=device,
        )

    @property
    def frames_seen(self) -> int:
        """How many frames the agent has seen since :meth:`reset` (0 before it)."""
        return self._t + 1

    @property
    def anchor(self) -> int | None:
        """Two-layer: the frame (counted from the stream's first) that the next frame's pose is taken
        from, a(t + 1) after frame t; None for the other variants or before :meth:`reset`."""
        if not (self.model.has_second_layer and isinstance(self._state, RecurrentState)):
            return None
        return self._t - self._state.t

    @property
    def depth_encoder(self) -> ResNetEncoder | None:
        """The DEnc the stream runs: an inference copy with batch norm folded, made by :meth:`reset`
        (so it does not follow training in between); None before it or when the pose net reads no
        depth. Changes to it (``.compile()``, say) last until the next :meth:`reset`."""
        return self._depth_encoder

    def reset(self, observation: Observation) -> None:
        """Start a new stream at ``observation`` (frame 0): zero recurrent states, empty memory.

        Args:
            observation: a dict with ``"image"`` ``[H, W, 3]`` uint8 (an env observation; other
                keys are ignored), an ``[H, W, 3]`` uint8 array, a ``[3, H, W]`` float tensor in
                [0, 1], or an object with such an ``image`` attribute (a source's frame).
        """
        self.model.eval()
        self._state, self._t = None, -1  # a failed reset leaves no stale stream behind
        # folded anew at every reset: the model's weights may have been trained since the last one
        pose_net = self.model.pose_net
        uses_depth = isinstance(pose_net, RecurrentPoseNet) and pose_net.uses_depth
        self._depth_encoder = fold_batchnorm(self.model.depth_net.encoder) if uses_depth else None
        self.image_size = self._fixed_size
        with torch.inference_mode():
            frame = self._frame(observation, "observation")
            self._state = self.model.pose_net.init_state(frame, self._depth_feature(frame))
        self._previous_abs = np.eye(4)
        self._t = 0

    def act(self, observation: Observation) -> np.ndarray:
        """Advance by one frame and return T^_{t-1->t} for it.

        Args:
            observation: the new frame, as for :meth:`reset`.

        Returns:
            float32 ``[6]``: (rx, ry, rz, tx, ty, tz) of T^_{t-1->t} (see :func:`ltmvo.geometry.se3.from_vec`).
        """
        return self._advance(observation)[0]

    def run(self, frames: torch.Tensor | Iterable[Observation]) -> np.ndarray:
        """Stream a whole sequence from a fresh start: :meth:`reset` on the first frame, :meth:`act` on the rest.

        Args:
            frames: ``[N, 3, H, W]`` in [0, 1], or an iterable of observations (dicts, uint8 arrays,
                ``[3, H, W]`` tensors, or frames with an ``image``; a source can be passed as it is).

        Returns:
            float64 ``[N-1, 4, 4]``: entry t-1 is T^_{t-1->t}, ready for
            :func:`ltmvo.evaluation.trajectory.chain`.
        """
        if isinstance(frames, torch.Tensor):
            if frames.dim() != 4:
                raise ShapeError(f"frames: expected a tensor [N, 3, H, W], got {list(frames.shape)}")
            frames = frames.unbind(0)
        iterator = iter(frames)
        try:
            first = next(iterator)
        except StopIteration:
            raise ValueError("frames: expected at least one frame, got none") from None
        self.reset(first)
        poses = [self._advance(obs)[1] for obs in iterator]
        return np.stack(poses) if poses else np.zeros((0, 4, 4))

    # -- internals ------------------------------------------------------------------------------

    def _advance(self, observation: Observation) -> tuple[np.ndarray, np.ndarray]:
        """One frame: (float32 [6] action, float64 [4, 4] T^_{t-1->t})."""
        if self._state is None:
            raise LtmvoError("act: the stream has not started; call reset(first observation) first")
        pose_net = self.model.pose_net
        with torch.inference_mode():
            frame = self._frame(observation, "observation")
            # only the 6-vectors leave the device; the one pose per frame is composed on the host
            out, state = pose_net.step(frame, self._state, self._depth_feature(frame), matrices=False)
            key = "abs_vec" if self.model.has_second_layer else "rel_vec"
            net_vec = out[key][0].double().cpu().numpy()
        if self.model.has_second_layer:
            current_abs = se3_numpy.from_vec(net_vec)  # T^_{a->t}
            rel = current_abs @ se3_numpy.inverse(self._previous_abs)
            vec = se3_numpy.to_vec(rel)
            if state.t == self.snippet_length - 1:
                state = pose_net.reanchor(state)  # type: ignore[union-attr,arg-type]
                current_abs = np.eye(4)
            self._previous_abs = current_abs
        else:
            vec, rel = net_vec, se3_numpy.from_vec(net_vec)
        self._state, self._t = state, self._t + 1
        return vec.astype(np.float32), rel

    def _depth_feature(self, frame: torch.Tensor) -> torch.Tensor | None:
        """DEnc(frame) ``[1, Cd, H/32, W/32]`` where the pose net reads it, else None (not computed)."""
        if self._depth_encoder is None:
            return None
        return self._depth_encoder(frame)[-1]

    def _frame(self, observation: Observation, name: str) -> torch.Tensor:
        """The observation as a network input ``[1, 3, h, w]`` in [0, 1] at ``image_size``, on the device."""
        image = observation
        if isinstance(observation, Mapping):
            if "image" not in observation:
                raise ValueError(f"{name}: a dict observation needs an 'image' entry, got keys {sorted(observation)}")
            image = observation["image"]
        elif not isinstance(observation, (np.ndarray, torch.Tensor)) and hasattr(observation, "image"):
            image = observation.image
        if isinstance(image, torch.Tensor):
            if image.dim() != 3 or image.shape[0] != 3 or not image.is_floating_point():
                got = f"{image.dtype} {list(image.shape)}"
                raise ShapeError(f"{name}: expected an image tensor [3, H, W] of floats in [0, 1], got {got}")
            size = (int(image.shape[1]), int(image.shape[2]))
            if self.image_size is not None and size != self.image_size:
                image = torch.from_numpy(self._resize(image.permute(1, 2, 0).float().cpu().numpy())).permute(2, 0, 1)
            tensor = image.to(self.device, torch.float32)
        elif isinstance(image, np.ndarray):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                got = f"{image.dtype} {list(image.shape)}"
                raise ShapeError(f"{name}: expected an image array [H, W, 3] of uint8, got {got}")
            size = (int(image.shape[0]), int(image.shape[1]))
            if self.image_size is not None and size != self.image_size:
                image = self._resize(image)
            tensor = torch.from_numpy(np.ascontiguousarray(image)).to(self.device).permute(2, 0, 1).float() / 255.0
        else:
            raise TypeError(
                f"{name}: expected a dict with 'image', an [H, W, 3] uint8 array or a [3, H, W] tensor, "
                f"got {type(observation).__name__}"
            )
        if self.image_size is None:
            self.image_size = size
        return tensor.unsqueeze(0)

    def _resize(self, image: np.ndarray) -> np.ndarray:
        """``[H, W, 3]`` (uint8 or float32) -> ``[h, w, 3]`` at ``image_size``, area-averaged."""
        height, width = self.image_size  # type: ignore[misc]
        return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


class OnLearnedPose:
    """The base of agents that stream a :class:`StreamingVO` alongside and build on its pose.

    It gives them the streaming model (``model``, ``device``) and the observation's intrinsics;
    each subclass answers ``reset`` and ``act`` itself.

    Args:
        learned: the trained model as a streaming agent (it streams every frame, so its recurrent
            state is always current).
    """

    #: What needs the intrinsics, for the error an observation without them gets.
    needs_intrinsics = "this agent"

    def __init__(self, learned: StreamingVO) -> None:
        self.learned = learned

    @property
    def model(self) -> torch.nn.Module:
        """The trained model (its depth net gives the disparities)."""
        return self.learned.model

    @property
    def device(self) -> torch.device:
        return self.learned.device

    def _intrinsics(self, observation: Observation) -> np.ndarray:
        """``[3, 3]`` float64 K of the observed image (an env observation's ``"intrinsics"``)."""
        if not isinstance(observation, Mapping) or "intrinsics" not in observation:
            needs = self.needs_intrinsics
            raise ValueError(f"observation: {needs} needs the frame's 'intrinsics' (an env observation)")
        return np.asarray(observation["intrinsics"], dtype=np.float64)
