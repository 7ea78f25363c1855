"""The snippet batch that stage 1 trains on and its callbacks read.

A batch is a dict (what ``envs.snippets``' datasets yield, collated):

- ``"frames"``: ``[B, N, 3, H, W]`` float in [0, 1], the unaugmented snippet (what the losses see);
- ``"frames_aug"``: ``[B, N, 3, H, W]`` the network inputs (colour-augmented ``frames``, or
  absent: then ``frames`` themselves);
- ``"K"``: ``[B, 3, 3]`` intrinsics of the frames;
- anything else (ground-truth ``"poses"``, indices) is ignored: training is self-supervised.
"""

from __future__ import annotations

from typing import Any

import torch

from ltmvo.errors import ShapeError, check_shape

__all__ = ["split_batch"]


def split_batch(batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The loss frames, the network inputs and the intrinsics of a snippet batch.

    Args:
        batch: ``{"frames": [B, N, 3, H, W], "frames_aug": [B, N, 3, H, W] (optional), "K": [B, 3, 3], ...}``.

    Returns:
        ``(frames, inputs, K)``: contiguous images, K in the frames' dtype.
    """
    if not isinstance(batch, dict):
        raise ShapeError(f"batch: expected a dict with 'frames' and 'K', got {type(batch).__name__}")
    for key in ("frames", "K"):
        if key not in batch:
            raise ShapeError(f"batch: missing {key!r} (keys: {sorted(batch)})")
    frames = batch["frames"]
    check_shape(frames, ["B", "N", 3, "H", "W"], "batch['frames']")
    inputs = batch.get("frames_aug", frames)
    check_shape(inputs, list(frames.shape), "batch['frames_aug']")
    K = batch["K"]
    check_shape(K, [frames.shape[0], 3, 3], "batch['K']")
    # Images decoded as HWC and permuted arrive with channels-last strides; with such inputs the
    # networks' CPU backward crashed intermittently (torch 2.13), with contiguous ones never.
    return frames.contiguous(), inputs.contiguous(), K.to(frames.dtype)
