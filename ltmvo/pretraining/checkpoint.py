"""FlowNet-S checkpoints of the procedural pretraining, and loading a pose encoder's start (PEnc).

A pretraining checkpoint is laid out like FlowNetPytorch's ``flownets_EPE1.951.pth.tar``: a dict
whose ``state_dict`` holds the whole network under FlowNetPytorch's key names (``conv1.0.weight``
... ``upsampled_flow3_to_2.weight``), beside ``arch`` and ``div_flow``, plus plain metadata (width,
preset, image size, steps, seed, learning rate, batch, generator version, held-out EPE). It holds
only builtins and tensors, so it loads with ``weights_only=True``, into a
:class:`~ltmvo.nn.flownet.FlowNetSEncoder` with :func:`~ltmvo.nn.flownet.load_flownet_weights`
or into a whole :class:`~ltmvo.nn.flownet_decoder.FlowNetS` with
:func:`~ltmvo.nn.flownet_decoder.load_flownets_weights`.
"""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ltmvo.files import atomic_write
from ltmvo.nn.flownet import load_flownet_state
from ltmvo.nn.flownet_decoder import DIV_FLOW, FlowNetS, flownets_state_dict
from ltmvo.nn.resnet import scaled_channels
from ltmvo.nn.weights import WeightsError, read_weights, state_dict_from

if TYPE_CHECKING:
    from ltmvo.nn.vo_model import VOModel

__all__ = ["FORMAT", "save_pretrained", "checkpoint_metadata", "load_pose_init"]

FORMAT = "ltmvo-flownets-pretraining-1"
"""The ``format`` entry of this project's pretraining checkpoints."""


def save_pretrained(path: str | PathLike[str], model: FlowNetS, metadata: Mapping[str, Any]) -> Path:
    """Write ``model`` and ``metadata`` (builtins only: str, int, float, bool, None, lists) to ``path``.

    Returns:
        ``path``, written atomically.
    """
    payload = {"format": FORMAT, "arch": "flownets", "div_flow": DIV_FLOW, **metadata}
    payload["state_dict"] = {k: v.detach().cpu().clone() for k, v in flownets_state_dict(model).items()}
    return atomic_write(path, lambda f: torch.save(payload, f))


def checkpoint_metadata(path: str | PathLike[str]) -> dict[str, Any]:
    """Everything in a FlowNet-S checkpoint but its weights (``{}`` for a bare state dict)."""
    data = read_weights(path)
    if not isinstance(data, Mapping) or "state_dict" not in data:
        return {}
    return {k: v for k, v in data.items() if k != "state_dict"}


def load_pose_init(model: VOModel, path: str | PathLike[str]) -> dict[str, Any]:
    """Start ``model``'s pose encoder PEnc from a FlowNet-S checkpoint.

    Accepts FlowNetPytorch's FlowNetS(batchNorm=False) files (FlyingChairs, width 1.0) and this
    project's pretraining checkpoints (any width); the expanding part of either is ignored.

    Args:
        model: a :class:`~ltmvo.nn.vo_model.VOModel` (its ``pose_net.encoder`` is loaded).
        path: the checkpoint.

    Returns:
        the checkpoint's metadata (:func:`checkpoint_metadata`).

    Raises:
        MissingFileError: no such file (a ``FileNotFoundError`` too).
        WeightsError: an unreadable or unsafe file, one that is no PyTorch checkpoint, weights
            holding NaN or inf, or a network that is not the model's width (the message names the
            file and both widths).
    """
    encoder = model.pose_net.encoder
    data = read_weights(path)
    state = state_dict_from(data, path)
    conv1 = state.get("conv1.0.weight")
    if conv1 is not None and conv1.ndim == 4 and conv1.shape[0] != encoder.conv1[0].out_channels:
        recorded = data.get("width") if isinstance(data, Mapping) else None
        theirs = f"width {recorded}" if recorded is not None else f"about width {conv1.shape[0] / 64:g}"
        raise WeightsError(
            f"{path}: a FlowNet-S of {theirs} (conv1 has {conv1.shape[0]} channels), but the model's pose "
            f"encoder has width {encoder.width:g} ({scaled_channels(64, encoder.width)} channels); pretrain at "
            "the run's preset or choose a checkpoint of its width"
        )
    load_flownet_state(encoder, state, path)
    return {k: v for k, v in data.items() if k != "state_dict"} if isinstance(data, Mapping) else {}
