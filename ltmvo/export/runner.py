"""The Python side of an exported step: the state between frames, the anchor window, the poses.

:class:`StepRunner` answers what :class:`ltmvo.agent.StreamingVO` answers (T^_{t-1->t} per frame,
T_{a->b} mapping camera-a points into camera b) from any backend that maps the step's named inputs
to its named outputs (see :mod:`ltmvo.export.steps`):

- :class:`ModuleBackend`: the eager step module, or a TorchScript module loaded from a file;
- :class:`OnnxBackend`: an onnxruntime session on an ONNX file.

Bookkeeping here, not in the graph: I_{t-1} and the anchor I_a are frames the runner keeps; the
two-layer net's absolute poses T^_{a->t} are turned into relative ones on the host,
T^_{t-1->t} = T^_{a->t} (T^_{a->t-1})^{-1}; every N - 1 frames (N = ``snippet_length``) the last
frame seen becomes the anchor (with its DEnc features), as :meth:`ltmvo.nn.pose_net.RecurrentPoseNet.reanchor`
does, and each state tensor is kept or reset as its :class:`~ltmvo.export.steps.StateTensor` says.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np
import torch

from ltmvo.errors import LtmvoError, ShapeError
from ltmvo.export.steps import initial_value
from ltmvo.geometry import se3_numpy

__all__ = ["Backend", "ModuleBackend", "OnnxBackend", "StepRunner"]

Backend = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]
"""Named float32 inputs -> named float32 outputs of one step."""


class ModuleBackend:
    """A step module (eager or TorchScript) called with the inputs in order, without autograd.

    Args:
        module: takes the inputs positionally and returns a tuple of the outputs in order.
        outputs: the output names, in order.
        inputs: the input names, in order.
    """

    def __init__(self, module: torch.nn.Module, inputs: Sequence[str], outputs: Sequence[str]) -> None:
        self.module, self.inputs, self.outputs = module, tuple(inputs), tuple(outputs)

    def __call__(self, feed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        with torch.inference_mode():
            values = self.module(*(torch.from_numpy(feed[name]) for name in self.inputs))
        return {name: value.numpy() for name, value in zip(self.outputs, values, strict=True)}


class OnnxBackend:
    """An onnxruntime session on the CPU (one thread unless ``threads`` says otherwise).

    Args:
        path_or_bytes: the ONNX file (or its bytes).
        threads: intra-op threads of the session.
    """

    def __init__(self, path_or_bytes: str | bytes, threads: int = 1) -> None:
        import onnxruntime  # the optional dependency group "export"

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(
            path_or_bytes, sess_options=options, providers=["CPUExecutionProvider"]
        )
        self.outputs = [o.name for o in self.session.get_outputs()]

    def __call__(self, feed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return dict(zip(self.outputs, self.session.run(self.outputs, feed), strict=True))


class StepRunner:
    """Frame-by-frame VO over an exported step: ``reset(first)``, then ``act(frame)`` per frame.

    Args:
        backend: runs one step (:class:`ModuleBackend`, :class:`OnnxBackend`).
        signature: the step's :meth:`~ltmvo.export.steps.StreamingStep.signature`.
        snippet_length: N; the two-layer window spans N frames.

    Frames: ``[3, H, W]`` floats in [0, 1] (tensor or array), ``[H, W, 3]`` uint8 arrays, or dicts
    with such an ``"image"`` (environment observations); another size than the step's is resized
    with ``cv2.INTER_AREA``, as :class:`~ltmvo.agent.StreamingVO` does.
    """

    def __init__(self, backend: Backend, signature: Mapping[str, Any], snippet_length: int) -> None:
        if isinstance(snippet_length, bool) or not isinstance(snippet_length, int) or snippet_length < 2:
            raise ValueError(f"snippet_length: expected an integer >= 2, got {snippet_length!r}")
        self.backend = backend
        self.signature = dict(signature)
        self.snippet_length = snippet_length
        self.image_size = tuple(int(v) for v in signature["image_size"])
        self.absolute = "abs_vec" in signature["vectors"]
        self._state: dict[str, np.ndarray] | None = None
        self._frames: dict[str, np.ndarray] = {}
        self._depth: np.ndarray | None = None  # DEnc's features of I_{t-1}, the next anchor's
        # their names, from the file (files written before the rename call them depth, anchor_depth)
        self._depth_in = signature["extra_inputs"][0]["name"] if signature["extra_inputs"] else None
        self._depth_out = signature["extra_outputs"][0] if signature["extra_outputs"] else None
        self._previous_abs = np.eye(4)  # T^_{a->t-1}
        self._t = 0  # frames since the anchor

    @property
    def frames_since_anchor(self) -> int:
        """Two-layer: frames seen since the anchor I_a (0 right after :meth:`reset` or a re-anchoring);
        the other variants count the frames since :meth:`reset`."""
        return self._t

    def reset(self, observation: Any) -> None:
        """Start a stream at ``observation``: zero state, the frame as I_{t-1} and I_a."""
        frame = self._frame(observation)
        self._frames = {name: frame for name in self.signature["frames"] if name != "frame"}
        self._state = {s["name"]: initial_value(s) for s in self.signature["state"]}
        self._depth = None
        if self.signature["extra_inputs"]:
            # DEnc(I_0) from the step itself, its poses unused: one file serves the whole stream
            feed = {"frame": frame, **self._frames, **self._state}
            feed.update({s["name"]: initial_value(s) for s in self.signature["extra_inputs"]})
            self._depth = self.backend(feed)[self._depth_out]
        self._previous_abs, self._t = np.eye(4), 0

    def act(self, observation: Any) -> np.ndarray:
        """Advance by one frame: float32 ``[6]``, the 6-vector of T^_{t-1->t}."""
        return self._advance(observation)[0]

    def run(self, frames: Sequence[Any]) -> np.ndarray:
        """``reset`` on the first frame, ``act`` on the rest: float64 ``[N-1, 4, 4]``, entry t-1 T^_{t-1->t}."""
        iterator = iter(frames)
        try:
            self.reset(next(iterator))
        except StopIteration:
            raise ValueError("frames: expected at least one frame, got none") from None
        poses = [self._advance(f)[1] for f in iterator]
        return np.stack(poses) if poses else np.zeros((0, 4, 4))

    def _advance(self, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        if self._state is None:
            raise LtmvoError("act: the stream has not started; call reset(first observation) first")
        frame = self._frame(observation)
        feed = {"frame": frame, **self._frames, **self._state}
        if self._depth is not None:
            feed[self._depth_in] = self._depth
        out = self.backend(feed)
        self._state = {name: out[f"{name}_next"] for name in self._state}
        self._frames["previous"] = frame
        depth = out.get(self._depth_out) if self._depth_out else None
        self._t += 1
        if self.absolute:
            current_abs = se3_numpy.from_vec(out["abs_vec"][0].astype(np.float64))  # T^_{a->t}
            rel = current_abs @ se3_numpy.inverse(self._previous_abs)
            vec = se3_numpy.to_vec(rel)
            if self._t == self.snippet_length - 1:
                self._reanchor(frame, depth)
                current_abs = np.eye(4)
            self._previous_abs = current_abs
        else:
            vec = out["rel_vec"][0].astype(np.float64)
            rel = se3_numpy.from_vec(vec)
        return vec.astype(np.float32), rel

    def _reanchor(self, frame: np.ndarray, depth: np.ndarray | None) -> None:
        """The last frame seen becomes I_a; each state tensor is kept or reset as declared."""
        if "anchor" in self._frames:
            self._frames["anchor"] = frame
        if depth is not None:
            self._depth = depth
        for spec in self.signature["state"]:
            if spec["on_reanchor"] == "reset":
                self._state[spec["name"]] = initial_value(spec)  # type: ignore[index]
        self._t = 0

    def _frame(self, observation: Any) -> np.ndarray:
        """The observation as the step's ``[1, 3, H, W]`` float32 input."""
        image = observation["image"] if isinstance(observation, Mapping) else observation
        if isinstance(image, torch.Tensor):
            image = image.detach().cpu().numpy()
        if not isinstance(image, np.ndarray):
            raise TypeError(f"observation: expected an image array or tensor, got {type(observation).__name__}")
        if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
            hwc = image
        elif image.ndim == 3 and image.shape[0] == 3 and np.issubdtype(image.dtype, np.floating):
            hwc = image.transpose(1, 2, 0).astype(np.float32)
        else:
            got = f"{image.dtype} {list(image.shape)}"
            raise ShapeError(f"observation: expected [H, W, 3] uint8 or [3, H, W] floats in [0, 1], got {got}")
        height, width = self.image_size
        if hwc.shape[:2] != (height, width):
            hwc = cv2.resize(hwc, (width, height), interpolation=cv2.INTER_AREA)
        chw = np.ascontiguousarray(hwc.transpose(2, 0, 1), dtype=np.float32)
        if image.dtype == np.uint8:
            chw /= 255.0
        return chw[None]
