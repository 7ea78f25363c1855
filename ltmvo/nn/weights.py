"""Safe loading of weight files into networks.

Every weight file ltmvo reads goes through :func:`read_weights`: ``torch.load`` with
``weights_only=True``, so a file whose pickle would construct arbitrary objects or call functions
is refused before anything in it runs, and a file that is no PyTorch checkpoint at all (text, an
image, a truncated download) is one :class:`WeightsError` naming it. :func:`state_dict_from` finds
the state dict inside and refuses NaN or infinite weights (:func:`check_finite`); :func:`load_into`
then loads it strictly and names every missing, unexpected or mis-shaped key.
"""

from __future__ import annotations

import pickle
from collections.abc import Collection, Mapping
from os import PathLike
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ltmvo.errors import CheckpointError, MissingFileError

__all__ = ["WeightsError", "check_finite", "read_weights", "state_dict_from", "load_into"]

_MAX_LISTED = 12
_ZIP_SIGNATURE = b"PK\x03\x04"  # torch.save's default format is a zip archive
_PICKLE_PROTOCOL = 0x80  # the first byte of a pickle of protocol 2 or later (torch's legacy format)


class WeightsError(CheckpointError, ValueError):
    """A weight file is unreadable, unsafe, or does not match the network it is loaded into."""


def read_weights(path: str | PathLike[str]) -> Any:
    """Read a ``torch.save``-d file without executing any pickled code.

    Args:
        path: the file.

    Returns:
        Whatever the file holds (a state dict, or a checkpoint dict around one), on the CPU.

    Raises:
        MissingFileError: ``path`` does not exist (a ``FileNotFoundError`` too).
        WeightsError: the file is not a PyTorch checkpoint (text, another format), is truncated
            or corrupt, or its pickle would run code or build objects other than tensors and plain
            containers.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path}: weights file not found")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises KeyError/IndexError/RuntimeError/EOFError for non-torch files
        raise WeightsError(_unreadable(path, err)) from None


def _unreadable(path: Path, err: Exception) -> str:
    """Why ``torch.load`` failed on ``path``, in one line."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(4)
    except OSError as error:
        return f"{path}: cannot read the file ({error.strerror or error})"
    if not head:
        return f"{path}: not a PyTorch checkpoint (the file is empty)"
    torch_like = head.startswith(_ZIP_SIGNATURE) or head[0] == _PICKLE_PROTOCOL
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    refusal = next((line for line in lines if "GLOBAL" in line or "Unsupported" in line), None)
    if isinstance(err, pickle.UnpicklingError) and refusal and (torch_like or "GLOBAL" in refusal):
        # the weights-only unpickler met a global or an instruction it does not allow
        return (
            f"{path}: refused: the file's pickle would build objects or call code beyond tensors "
            f"and plain containers (loaded with weights_only=True). Detail: {refusal[:200]}"
        )
    if torch_like:
        first_sentence = " ".join(str(err).split()).split(". ")[0][:200]
        return f"{path}: a truncated or corrupt PyTorch checkpoint ({type(err).__name__}: {first_sentence})"
    return (
        f"{path}: not a PyTorch checkpoint (neither the zip archive torch.save writes nor a pickle; it starts {head!r})"
    )


def check_finite(state: Mapping[str, torch.Tensor], path: str | PathLike[str]) -> None:
    """Refuse weights holding NaN or infinite values, naming the file and the first such tensor.

    A diverged run saves such weights without complaint; loaded, they would only surface much
    later, as NaN poses, instead of at the file that holds them.

    Raises:
        WeightsError: a floating-point tensor with a NaN or an infinite value (state dict order).
    """
    for name, tensor in state.items():
        if (tensor.is_floating_point() or tensor.is_complex()) and not bool(torch.isfinite(tensor).all()):
            nan, inf = int(torch.isnan(tensor).sum()), int(torch.isinf(tensor).sum())
            raise WeightsError(
                f"{path}: tensor {name!r} {list(tensor.shape)} holds {nan} NaN and {inf} infinite values "
                "(weights of a diverged run?); refused"
            )


def state_dict_from(
    obj: Any, path: str | PathLike[str], *, keys: tuple[str, ...] = ("state_dict",)
) -> dict[str, torch.Tensor]:
    """Return the state dict inside a loaded file, unwrapping checkpoint dicts.

    Args:
        obj: what :func:`read_weights` returned.
        path: the file, for messages.
        keys: entries that may hold the state dict in a checkpoint dict, tried in order.

    Returns:
        The mapping of parameter names to tensors. A ``module.`` prefix on every key (a model
        saved from ``nn.DataParallel``) is removed.

    Raises:
        WeightsError: no mapping of names to tensors is found, or a tensor holds NaN or inf
            (:func:`check_finite`).
    """
    if isinstance(obj, Mapping):
        for key in keys:
            if key in obj and isinstance(obj[key], Mapping):
                obj = obj[key]
                break
    if not isinstance(obj, Mapping) or not obj:
        raise WeightsError(f"{path}: expected a state dict (names -> tensors), got {type(obj).__name__}")
    bad = [k for k, v in obj.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise WeightsError(f"{path}: entries that are not named tensors: {_listing(map(str, bad))}")
    state = dict(obj)
    if all(k.startswith("module.") for k in state):
        state = {k[len("module.") :]: v for k, v in state.items()}
    check_finite(state, path)
    return state


def load_into(
    module: nn.Module,
    state: Mapping[str, torch.Tensor],
    path: str | PathLike[str],
    *,
    optional: Collection[str] = (),
    hint: str = "",
) -> None:
    """Load ``state`` into ``module`` strictly, naming every mismatch.

    Args:
        module: the network.
        state: parameter and buffer tensors by name (already filtered of keys to ignore).
        path: the file they came from, for messages.
        optional: names of the module's entries that may be absent from ``state`` (they keep
            their current values), e.g. BatchNorm's ``num_batches_tracked`` in old files.
        hint: appended to the message of a mismatch, e.g. a likely cause.

    Raises:
        WeightsError: keys missing from ``state``, keys ``module`` does not have, or shapes that
            differ; the message lists them.
    """
    own = module.state_dict()
    missing = [k for k in own if k not in state and k not in optional]
    unexpected = [k for k in state if k not in own]
    shapes = [
        f"{k}: file {list(state[k].shape)} vs network {list(own[k].shape)}"
        for k in own
        if k in state and state[k].shape != own[k].shape
    ]
    problems = []
    if missing:
        problems.append(f"missing keys ({len(missing)}): {_listing(missing)}")
    if unexpected:
        problems.append(f"unexpected keys ({len(unexpected)}): {_listing(unexpected)}")
    if shapes:
        problems.append(f"shape mismatches ({len(shapes)}): {_listing(shapes)}")
    if problems:
        text = f"{path}: does not match {type(module).__name__}; " + "; ".join(problems)
        raise WeightsError(text + (f". {hint}" if hint else ""))
    full = dict(own)
    full.update(state)
    module.load_state_dict(full, strict=True)


def _listing(items: Any) -> str:
    items = list(items)
    shown = ", ".join(items[:_MAX_LISTED])
    return shown + (f", ... ({len(items) - _MAX_LISTED} more)" if len(items) > _MAX_LISTED else "")
