"""Reading images and small text files with errors that name the file and the line.

:func:`read_lines` (text files) is :func:`ltmvo.textfiles.read_lines`, shared with the evaluation
readers.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ltmvo.errors import DataError
from ltmvo.textfiles import read_lines

__all__ = ["decode_image", "read_image", "read_image_resized", "read_lines", "require_dir", "require_file", "to_rgb"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"
_JPEG_SIGNATURE = b"\xff\xd8"
_JPEG_END = b"\xff\xd9"


def require_dir(path: Path, what: str) -> Path:
    """``path`` if it is a folder, else a :class:`DataError` saying what was expected there."""
    if not path.is_dir():
        raise DataError(f"{path}: {what} not found (no such folder)")
    return path


def require_file(path: Path, what: str) -> Path:
    """``path`` if it is a file, else a :class:`DataError` saying what was expected there."""
    if not path.is_file():
        raise DataError(f"{path}: {what} not found (no such file)")
    return path


def read_image(path: str | Path) -> np.ndarray:
    """Read an 8-bit image file as RGB ``[H, W, 3]`` uint8 (grey images replicated to 3 channels).

    A truncated PNG or JPEG (the end marker is missing) and a file OpenCV cannot decode are errors
    naming the file, rather than a silently half-grey image.

    Args:
        path: an image file (PNG, JPEG or anything ``cv2.imdecode`` reads).

    Returns:
        ``[H, W, 3]`` uint8 RGB.

    Raises:
        DataError: missing, empty, truncated, undecodable or not 8-bit.
    """
    return to_rgb(decode_image(path), str(path))


def read_image_resized(
    path: str | Path, expected: tuple[int, int], size: tuple[int, int], interpolation: int
) -> np.ndarray:
    """:func:`read_image` of ``path`` resized to ``size`` = ``(height, width)``, as RGB uint8.

    The image is resized in its stored channels (one for a grey camera) and converted to RGB after,
    which gives the same pixels as converting first (both are per-channel) at a fraction of the cost
    on full-size frames.

    Raises:
        DataError: as :func:`read_image`, or a file whose size is not ``expected`` ``(height, width)``.
    """
    image = decode_image(path)
    if image.shape[:2] != tuple(expected):
        raise DataError(
            f"{path}: expected a {expected[0]}x{expected[1]} image like the sequence's first, "
            f"got {image.shape[0]}x{image.shape[1]}"
        )
    return to_rgb(cv2.resize(image, (size[1], size[0]), interpolation=interpolation), str(path))


def decode_image(path: str | Path) -> np.ndarray:
    """The 8-bit image in ``path`` as OpenCV decodes it (grey ``[H, W]``, BGR or BGRA), checked.

    Raises:
        DataError: missing, empty, truncated, undecodable or not 8-bit.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: image file not found")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as error:
        raise DataError(f"{path}: cannot read the image file ({error.strerror or error})") from None
    if data.size == 0:
        raise DataError(f"{path}: the image file is empty")
    head, tail = data[:8].tobytes(), data[-16:].tobytes()
    if head == _PNG_SIGNATURE and not tail.endswith(_PNG_END):
        raise DataError(f"{path}: truncated PNG (the file ends before its IEND chunk)")
    if head.startswith(_JPEG_SIGNATURE) and _JPEG_END not in tail:
        raise DataError(f"{path}: truncated JPEG (no end-of-image marker)")
    try:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as error:  # e.g. a header whose size exceeds OpenCV's pixel limit
        raise DataError(f"{path}: cannot decode the image ({str(error).strip().splitlines()[-1]})") from None
    if image is None:
        raise DataError(f"{path}: cannot decode the image (corrupt file or unsupported format)")
    if image.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit image, got {image.dtype} (e.g. a 16-bit depth map?)")
    return image


def to_rgb(image: np.ndarray, what: str) -> np.ndarray:
    """OpenCV's grey / BGR / BGRA uint8 image -> RGB ``[H, W, 3]`` (a new array)."""
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)  # 20x faster than np.repeat on a KITTI frame
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    raise DataError(f"{what}: unsupported image layout {image.shape}")
