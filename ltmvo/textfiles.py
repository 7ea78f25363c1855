"""Small text files (calibration, timestamps, image lists) read line by line, every fault named.

A binary file, text that is not UTF-8, a runaway line (``/dev/zero``, an image renamed ``.txt``)
or an unreadable file is a :class:`~ltmvo.errors.DataError` naming the file and the 1-based line,
never a ``UnicodeDecodeError`` or a read of a whole large file into memory.
"""

from __future__ import annotations

import codecs
import os
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from ltmvo.errors import DataError

__all__ = ["MAX_LINE_BYTES", "read_lines"]

#: The longest line accepted (bytes, newline included); KITTI's calibration rows are ~200 bytes.
MAX_LINE_BYTES = 1 << 16


def read_lines(path: str | os.PathLike[str], comment: str | None = None) -> Iterator[tuple[int, str]]:
    """Non-empty lines of a UTF-8 text file as (1-based line number, stripped text), comments removed.

    Args:
        path: the file.
        comment: text from this marker to the end of a line is dropped (e.g. ``"#"``).

    Yields:
        ``(line number, text)`` for every line with something left after stripping.

    Raises:
        DataError: the file cannot be opened or read, holds a NUL byte (binary), a line that is
            not UTF-8, or a line longer than :data:`MAX_LINE_BYTES`.
    """
    path = Path(path)
    try:
        handle = open(path, "rb")  # noqa: SIM115 (closed by the `with` below, which must not catch OSError)
    except OSError as error:
        raise DataError(f"{path}: cannot read the file ({error.strerror or error})") from None
    with handle:
        number = 0
        while raw := _next_line(handle, path, number + 1):
            number += 1
            if number == 1 and raw.startswith(codecs.BOM_UTF8):
                raw = raw[len(codecs.BOM_UTF8) :]
            text = _decode(raw, path, number)
            if comment:
                text = text.split(comment, 1)[0]
            text = text.strip()
            if text:
                yield number, text


def _next_line(handle: BinaryIO, path: Path, number: int) -> bytes:
    try:
        raw = handle.readline(MAX_LINE_BYTES + 1)
    except OSError as error:
        raise DataError(f"{path}:{number}: cannot read the file ({error.strerror or error})") from None
    if len(raw) > MAX_LINE_BYTES:
        raise DataError(f"{path}:{number}: a line longer than {MAX_LINE_BYTES} bytes: not a text file of this kind")
    return raw


def _decode(raw: bytes, path: Path, number: int) -> str:
    nul = raw.find(b"\0")
    if nul >= 0:
        raise DataError(f"{path}:{number}: a NUL byte at column {nul + 1}: a binary file, not text")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise DataError(
            f"{path}:{number}: not UTF-8 text (byte 0x{raw[error.start]:02x} at column {error.start + 1}): "
            "a binary file or another encoding"
        ) from None
