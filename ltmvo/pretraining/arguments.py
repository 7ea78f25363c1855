"""The argument checks that the generated datasets (flying shapes, primitive scenes) share."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

__all__ = ["is_integer", "check_integers", "check_split", "check_index"]


def is_integer(value: object) -> bool:
    """An int or a numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def check_integers(checks: Iterable[tuple[str, object, int]]) -> None:
    """Each ``(name, value, least)``: ``value`` is an integer >= ``least``, else a ValueError naming it."""
    for name, value, least in checks:
        if not is_integer(value) or value < least:
            raise ValueError(f"{name}: expected an integer >= {least}, got {value!r}")


def check_split(split: str, splits: Mapping[str, int]) -> None:
    """``split`` is one of ``splits``, else a ValueError listing them."""
    if split not in splits:
        raise ValueError(f"split: expected one of {list(splits)}, got {split!r}")


def check_index(index: object, length: int) -> int:
    """``index`` as an int in ``0 .. length - 1``, else a TypeError or an IndexError naming it."""
    if not is_integer(index):
        raise TypeError(f"index: expected an integer, got {type(index).__name__}")
    if not 0 <= index < length:
        raise IndexError(f"index: expected 0 <= index < {length}, got {index}")
    return int(index)
