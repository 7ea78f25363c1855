"""Export for deployment: a trained model's streaming step as an ONNX or TorchScript file.

Command line::

    python -m ltmvo.export --format onnx --out vo_step.onnx          # the shipped model
    python -m ltmvo.export CKPT --format torchscript --out vo_step.pt

``CKPT`` is an ltmvo checkpoint (:func:`ltmvo.checkpoints.save_checkpoint`) or a
Lightning ``.ckpt`` of an ltmvo training system; without it, the shipped model
(:mod:`ltmvo.shipped`). The file holds one streaming step at batch 1 and the checkpoint's image
size: the pose encoder, the depth encoder (two-layer nets that fuse DEnc, with batch norm folded),
the recurrent cells, and their state as explicit inputs and outputs
(:mod:`ltmvo.export.steps` names them). The loop around it (the previous frame, the anchor window,
composing the poses) is :class:`StepRunner`, which gives the same T^_{t-1->t} per frame as
:class:`ltmvo.agent.StreamingVO`; ONNX needs the optional dependencies ``pip install 'ltmvo[export]'``
(onnx, onnxruntime)::

    from ltmvo.export import load_runner

    runner = load_runner("vo_step.onnx")       # onnxruntime on the CPU
    poses = runner.run(frames)                 # [N-1, 4, 4], entry t-1: T^_{t-1->t}

Frames are ``[3, H, W]`` floats in [0, 1], ``[H, W, 3]`` uint8 arrays or environment observations
(dicts with ``"image"``); T_{a->b} maps points of camera a into camera b.
"""

from __future__ import annotations

from ltmvo.export.formats import ExportError, eager_runner, export_step, load_runner
from ltmvo.export.runner import ModuleBackend, OnnxBackend, StepRunner
from ltmvo.export.steps import build_step

__all__ = [
    "ExportError",
    "ModuleBackend",
    "OnnxBackend",
    "StepRunner",
    "build_step",
    "eager_runner",
    "export_step",
    "load_runner",
]
