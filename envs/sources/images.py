"""A folder of image files (PNG or JPEG, one size), in name order, as a source without ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from envs.sources.base import check_intrinsics
from envs.sources.io import decode_image, require_dir
from envs.sources.kitti import _ImageFiles
from envs.sources.video import _field_of_view
from ltmvo.errors import ArgumentError, DataError

__all__ = ["IMAGE_SUFFIXES", "ImageFolder"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _image_files(folder: Path) -> list[Path]:
    """The PNG/JPEG files of ``folder`` (not its subfolders), sorted by name."""
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DataError(f"{folder}: no PNG or JPEG images in the folder")
    return files


class ImageFolder(_ImageFiles):
    """The images of a folder as frames, sorted by file name (``000.png`` < ``001.png``; name
    frames with zero padding, as ``1.png`` < ``10.png`` < ``2.png``).

    The first image gives the size; every image must have it (a frame of another size is an error
    naming its file when the frame is read). Timestamps are frame / ``fps``.

    Args:
        path: the folder (``*.png``, ``*.jpg``, ``*.jpeg``, any case; other files are ignored).
        K: ``[3, 3]`` intrinsics in pixels of the images.
        fov_deg: horizontal field of view in degrees, instead of ``K`` (square pixels, principal
            point at the centre, as :class:`~envs.sources.video.VideoFile`).
        fps: frames per second of the timestamps.

    Raises:
        ArgumentError: neither or both of ``K`` and ``fov_deg``, a ``fov_deg`` outside (0, 180) or
            a ``fps`` that is not positive.
        DataError: a missing folder, one without images, or a first image that cannot be decoded.
    """

    def __init__(
        self, path: str | Path, K: np.ndarray | None = None, fov_deg: float | None = None, fps: float = 10.0
    ) -> None:
        if (K is None) == (fov_deg is None):
            raise ArgumentError(
                "ImageFolder needs the camera intrinsics: pass exactly one of K (3x3, in pixels of the images) "
                "or fov_deg (horizontal field of view)"
            )
        if not (isinstance(fps, (int, float)) and not isinstance(fps, bool) and math.isfinite(fps) and fps > 0):
            raise ArgumentError(f"fps: expected a positive frame rate, got {fps!r}")
        if fov_deg is not None:
            fov_deg = _field_of_view(fov_deg)
        self.path = require_dir(Path(path), "image folder")
        self.files = _image_files(self.path)
        height, width = decode_image(self.files[0]).shape[:2]
        if K is None:
            f = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
            K = np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])
        stamps = np.arange(len(self.files), dtype=np.float64) / float(fps)
        super().__init__(
            name=f"images-{self.path.name}", K=K, timestamps=stamps, poses=None, image_size=(height, width)
        )
        check_intrinsics(self.name, self.K, self.image_size)
