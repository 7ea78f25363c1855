"""The exception root of ltmvo and the shape check every public function opens with."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported lazily: evaluation code needs only numpy
    import torch


class LtmvoError(Exception):
    """Root of every error ltmvo raises on purpose."""


class ShapeError(LtmvoError, ValueError):
    """A tensor argument has the wrong shape."""


class DataError(LtmvoError, ValueError):
    """A file or an array holds something malformed (the message names file and line)."""


class ArgumentError(LtmvoError, ValueError):
    """An argument is outside what the function accepts (the message names the argument)."""


class MissingFileError(LtmvoError, FileNotFoundError):
    """A file that is needed does not exist (the message names it)."""


class CheckpointError(LtmvoError):
    """A checkpoint or weight file cannot be read safely, or does not hold what ltmvo needs."""


def check_shape(tensor: torch.Tensor, shape: Sequence[int | str], name: str) -> None:
    """Raise :class:`ShapeError` unless ``tensor`` matches ``shape``.

    Args:
        tensor: the tensor to check.
        shape: entries are ints (must match), letters (any size) or ``"*"`` (any number of
            leading dimensions, only as the first entry).
        name: the argument name used in the message.

    Example:
        >>> import torch
        >>> check_shape(torch.zeros(2, 4, 4), ["*", 4, 4], "T")
    """
    import torch

    if not isinstance(tensor, torch.Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor, got {type(tensor).__name__}")
    dims = list(shape)
    actual = tuple(tensor.shape)
    if dims and dims[0] == "*":
        fixed = dims[1:]
        ok = len(actual) >= len(fixed) and all(
            isinstance(d, str) or a == d for a, d in zip(actual[len(actual) - len(fixed) :], fixed)
        )
    else:
        ok = len(actual) == len(dims) and all(isinstance(d, str) or a == d for a, d in zip(actual, dims))
    if not ok:
        want = "[" + ", ".join(str(d) for d in dims) + "]"
        raise ShapeError(f"{name}: expected shape {want}, got {list(actual)}")
