"""Depth-net checkpoints of the procedural pretraining, and loading a depth net's start.

A depth pretraining checkpoint is a dict: ``format`` (:data:`DEPTH_FORMAT`), plain metadata
(channel scale, ResNet depth, image size, steps, seed, generator version, held-out Abs Rel) and
``state_dict``, the whole :class:`~ltmvo.nn.depth_net.DepthNet` (``encoder.*`` DEnc, ``decoder.*``)
under the names of :meth:`torch.nn.Module.state_dict`. It holds only builtins and tensors, so it
loads with ``weights_only=True``.

:func:`load_depth_init` also takes what the paper starts DEnc from, a torchvision ResNet file
(``resnet18-f37072fd.pth``): then the encoder alone is loaded.
"""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ltmvo.files import atomic_write
from ltmvo.nn.depth_net import DepthNet
from ltmvo.nn.resnet import load_torchvision_weights
from ltmvo.nn.weights import load_into, read_weights, state_dict_from

if TYPE_CHECKING:
    from ltmvo.nn.vo_model import VOModel

__all__ = ["DEPTH_FORMAT", "save_pretrained_depth", "load_depth_init"]

DEPTH_FORMAT = "ltmvo-depth-pretraining-1"
"""The ``format`` entry of this project's depth pretraining checkpoints."""


def save_pretrained_depth(path: str | PathLike[str], model: DepthNet, metadata: Mapping[str, Any]) -> Path:
    """Write ``model`` and ``metadata`` (builtins only) to ``path`` atomically; returns ``path``."""
    payload = {"format": DEPTH_FORMAT, **metadata}
    payload["state_dict"] = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return atomic_write(path, lambda f: torch.save(payload, f))


def load_depth_init(model: VOModel, path: str | PathLike[str]) -> dict[str, Any]:
    """Start ``model``'s depth net from ``path``: a depth pretraining checkpoint (encoder and decoder)
    or a torchvision ResNet file (the encoder, which must be of width 1.0).

    Returns:
        the checkpoint's metadata (``{}`` for a torchvision file).

    Raises:
        MissingFileError: no such file (a ``FileNotFoundError`` too).
        WeightsError: an unreadable or unsafe file, weights holding NaN or inf, or a net of another
            size (the message names the file and both channel scales).
    """
    data = read_weights(path)
    if not (isinstance(data, Mapping) and data.get("format") == DEPTH_FORMAT):
        load_torchvision_weights(model.depth_net.encoder, path)
        return {}
    state = state_dict_from(data, path)
    theirs, ours = data.get("channel_scale"), model.depth_net.feature_channels / 512
    hint = f"the file's depth net has channel scale {theirs}, the model's about {ours:g}; pretrain at the run's preset"
    load_into(model.depth_net, state, path, hint=hint)
    return {k: v for k, v in data.items() if k != "state_dict"}
