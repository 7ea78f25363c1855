"""KITTI calibration text files: ``key: numbers`` lines, or bare rows of projection matrices.

Two forms are read:

- labelled lines, ``P0: 718.856 0 607.19 ...`` (the odometry benchmark's ``calib.txt``, KITTI
  raw's ``calib_*.txt``; a ``calib_time:`` line is text and is skipped);
- bare rows, as many KITTI copies hold them: two to four lines of 12 numbers and no ``key:``,
  the 3x4 projection matrices of cameras 0, 1, ... in order, read as ``P0``, ``P1``, ...

numpy and the standard library only, so that a command line checks a ``--calib`` file before it
imports torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltmvo.errors import DataError, MissingFileError
from ltmvo.textfiles import read_lines

__all__ = ["read_calib_rows"]

# values of these keys are text (e.g. "calib_time: 09-Jan-2012 13:57:47"), not numbers
_TEXT_KEYS = frozenset({"calib_time"})
#: bare rows: the number of 3x4 projection matrices a file may hold (P0 first)
_BARE_ROWS = (2, 4)


def _numbers(text: str, path: Path, lineno: int, key: str) -> np.ndarray:
    """The finite float64 numbers of one line's values, else a DataError naming file, line and key."""
    fields = text.split()
    if not fields:
        raise DataError(f"{path}:{lineno}: key {key!r} has no numbers")
    try:
        numbers = np.array([float(x) for x in fields], dtype=np.float64)
    except ValueError:
        raise DataError(f"{path}:{lineno}: {key}: not a list of numbers: {text.strip()[:60]!r}") from None
    if not np.isfinite(numbers).all():
        raise DataError(f"{path}:{lineno}: {key}: NaN or infinite value in {text.strip()[:60]!r}")
    return numbers


def _is_bare(lines: list[tuple[int, str]]) -> bool:
    """Whether a file's lines are bare rows: no ``key:`` anywhere, and the first field a number."""
    if not lines or any(":" in text for _, text in lines):
        return False
    try:
        float(lines[0][1].split()[0])
    except ValueError:
        return False
    return True


def _bare_rows(lines: list[tuple[int, str]], path: Path) -> dict[str, tuple[np.ndarray, int]]:
    """Bare rows as ``{"P0": (12 values, line), "P1": ...}``; 2-4 rows of 12 numbers, else a DataError."""
    low, high = _BARE_ROWS
    if not low <= len(lines) <= high:
        raise DataError(
            f"{path}: {len(lines)} row(s) without 'key:'; a calibration file holds either 'P0: ...' lines or "
            f"{low} to {high} bare rows of 12 numbers (P0 first)"
        )
    rows = {}
    for camera, (lineno, text) in enumerate(lines):
        key = f"P{camera}"
        values = _numbers(text, path, lineno, key)
        if values.size != 12:
            raise DataError(f"{path}:{lineno}: {key} (bare row {camera + 1}): expected 12 numbers, got {values.size}")
        rows[key] = (values, lineno)
    return rows


def read_calib_rows(path: str | Path) -> dict[str, tuple[np.ndarray, int]]:
    """A KITTI calibration file -> ``{key: (float64 values, 1-based line)}``.

    Labelled lines keep their keys; bare rows are named ``P0``, ``P1``, ... in file order. A
    repeated key is an error rather than last-one-wins: a second ``P0:`` row (an identity pasted
    below the real one) would otherwise replace the calibration without a word.

    Raises:
        MissingFileError: no such file (a ``FileNotFoundError`` too).
        DataError: a binary or non-UTF-8 file, a line without ``key:`` in a labelled file, a key on
            two lines (both named), a key without numbers, a value that is not a finite number, bare
            rows that are not 2-4 rows of 12 numbers; the message names the file and the 1-based line.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path}: calibration file not found")
    lines = list(read_lines(path))
    if _is_bare(lines):
        return _bare_rows(lines, path)
    rows: dict[str, tuple[np.ndarray, int]] = {}
    first_line: dict[str, int] = {}
    for lineno, line in lines:
        key, sep, value = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise DataError(f"{path}:{lineno}: expected 'key: numbers', got {line[:60]!r}")
        if key in first_line:
            raise DataError(f"{path}:{lineno}: key {key!r} appears twice, on lines {first_line[key]} and {lineno}")
        first_line[key] = lineno
        if key not in _TEXT_KEYS:
            rows[key] = (_numbers(value, path, lineno, key), lineno)
    return rows
