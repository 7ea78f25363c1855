"""Safe loading of weight files into networks.

Every weight file ltmvo reads goes through :func:`read_weights`: ``torch.load`` with
``weights_only=True``, so a file whose pickle would construct arbitrary objects or call functions
is refused before anything in it runs. :func:`load_into` then loads a state dict strictly and
names every missing, unexpected or mis-shaped key.
"""

from __future__ import annotations

import pickle
from collections.abc import Collection, Mapping
from os import PathLike
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ltmvo.errors import LtmvoError

__all__ = ["WeightsError", "read_weights", "state_dict_from", "load_into"]

_MAX_LISTED = 12


class WeightsError(LtmvoError, ValueError):
    """A weight file is unreadable, unsafe, or does not match the network it is loaded into."""


def read_weights(path: str | PathLike[str]) -> Any:
    """Read a ``torch.save``-d file without executing any pickled code.

    Args:
        path: the file.

    Returns:
        Whatever the file holds (a state dict, or a checkpoint dict around one), on the CPU.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        WeightsError: the file is not a torch file, or its pickle would run code or build objects
            other than tensors and plain containers.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise WeightsError(
            f"{path}: refused: the file's pickle would build objects or call code beyond tensors "
            f"and plain containers (loaded with weights_only=True). Detail: {str(err).splitlines()[0]}"
        ) from err
    except Exception as err:  # torch raises KeyError/RuntimeError/EOFError for non-torch files
        raise WeightsError(f"{path}: not a readable torch weights file ({type(err).__name__}: {err})") from err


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
        WeightsError: no mapping of names to tensors is found.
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
