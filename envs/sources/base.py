"""Frames and sources: the finite, indexable sequences every loader, the env and the datasets share.

A source knows its metadata (intrinsics, timestamps, ground-truth poses, image size) when it is
constructed, so that errors in calibration, timestamp or pose files surface before any frame is
used; images are decoded (or rendered) only when a frame is asked for.

Poses are camera-to-world P_i (4x4, float64): X_world = P_i X_camera_i. Intrinsics K are 3x3 in
pixels of the frame's image, pixel centres at integer (u = column, v = row). Where K comes from the
user rather than a dataset (a video, an image folder), :func:`check_intrinsics` refuses a focal
length above ``MAX_FOCAL_FRAMES`` times the frame's larger side and a principal point more than one
frame's size outside the frame, as no camera's.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ltmvo.errors import ArgumentError, DataError, ShapeError
from ltmvo.geometry.camera import scale_intrinsics

__all__ = [
    "MAX_FOCAL_FRAMES",
    "Frame",
    "Resized",
    "Source",
    "Strided",
    "check_intrinsics",
    "frame_names",
    "origin_frames",
]

# The largest focal length, in multiples of the frame's larger side (a field of view of 0.57
# degrees): it keeps K, at any working size, far inside the env's observation bound.
MAX_FOCAL_FRAMES = 100.0


def check_intrinsics(name: str, K: np.ndarray, image_size: tuple[int, int]) -> None:
    """Refuse a K that no camera of frames of ``image_size`` has (a DataError naming ``name``)."""
    height, width = image_size
    limit = MAX_FOCAL_FRAMES * max(height, width)
    if np.abs(K[:2, :2]).max() > limit:
        raise DataError(
            f"{name}: intrinsics fx={K[0, 0]:g}, fy={K[1, 1]:g} (skew {K[0, 1]:g}) exceed {MAX_FOCAL_FRAMES:g} times "
            f"the {width}x{height} frame's size (a field of view under 0.6 degrees): not this camera's"
        )
    cx, cy = K[0, 2], K[1, 2]
    # measured from the frame's corner (pixel centres at +1/2), where resizing only scales it
    if not (-width <= cx + 0.5 <= 2 * width and -height <= cy + 0.5 <= 2 * height):
        raise DataError(
            f"{name}: the principal point ({cx:g}, {cy:g}) lies more than a frame's size outside the "
            f"{width}x{height} frame: not this camera's intrinsics"
        )


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame of a source.

    Attributes:
        image: ``[H, W, 3]`` uint8 RGB.
        K: ``[3, 3]`` float64 intrinsics in pixels of ``image``.
        timestamp: seconds (the source's clock; only differences matter).
        pose: ``[4, 4]`` float64 camera-to-world pose, or ``None`` without ground truth.
        index: the frame's position in its source (0-based).
    """

    image: np.ndarray
    K: np.ndarray
    timestamp: float
    pose: np.ndarray | None
    index: int


class Source(abc.ABC):
    """A finite sequence of frames: ``len(src)``, ``src[i]`` (negative indices and slices too).

    Subclasses pass the metadata to ``__init__`` and implement :meth:`_read_image`.

    Args:
        name: a short identifier (e.g. ``"kitti-odometry-06-cam0"``).
        K: ``[3, 3]`` intrinsics, shared by all frames.
        timestamps: ``[N]`` seconds, strictly increasing.
        poses: ``[N, 4, 4]`` camera-to-world ground truth, or ``None``.
        image_size: ``(height, width)`` of every image.
    """

    def __init__(
        self,
        *,
        name: str,
        K: np.ndarray,
        timestamps: np.ndarray,
        poses: np.ndarray | None,
        image_size: tuple[int, int],
    ) -> None:
        K = np.array(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise DataError(f"{name}: intrinsics must be a finite 3x3 matrix with positive focal lengths, got {K!r}")
        stamps = np.array(timestamps, dtype=np.float64).reshape(-1)
        if stamps.size == 0:
            raise DataError(f"{name}: the source has no frames")
        if not np.isfinite(stamps).all():
            raise DataError(f"{name}: non-finite timestamp at frame {int(np.flatnonzero(~np.isfinite(stamps))[0])}")
        bad = np.flatnonzero(np.diff(stamps) <= 0)
        if bad.size:
            raise DataError(
                f"{name}: timestamps must increase strictly, but frame {bad[0] + 1} ({stamps[bad[0] + 1]!r} s) "
                f"does not come after frame {bad[0]} ({stamps[bad[0]]!r} s)"
            )
        if poses is not None:
            poses = np.array(poses, dtype=np.float64)
            if poses.shape != (stamps.size, 4, 4):
                raise ShapeError(f"{name}: expected {stamps.size} poses of shape [4, 4], got {list(poses.shape)}")
            if not np.isfinite(poses).all():
                raise DataError(f"{name}: non-finite ground-truth pose")
        height, width = (int(v) for v in image_size)
        if height < 1 or width < 1:
            raise ArgumentError(f"{name}: image_size must be positive, got {image_size!r}")
        self.name = name
        self._K = K
        self._timestamps = stamps
        self._poses = poses
        self._image_size = (height, width)

    # -- metadata -------------------------------------------------------------------------------

    @property
    def has_ground_truth(self) -> bool:
        """Whether every frame has a ground-truth pose."""
        return self._poses is not None

    @property
    def has_depth(self) -> bool:
        """Whether :meth:`depth` gives exact depth maps (the synthetic source)."""
        return False

    @property
    def image_size(self) -> tuple[int, int]:
        """``(height, width)`` of every frame's image."""
        return self._image_size

    @property
    def K(self) -> np.ndarray:
        """``[3, 3]`` float64 intrinsics in pixels of the images (a copy)."""
        return self._K.copy()

    @property
    def timestamps(self) -> np.ndarray:
        """``[N]`` float64 seconds (a copy)."""
        return self._timestamps.copy()

    @property
    def poses(self) -> np.ndarray | None:
        """``[N, 4, 4]`` float64 camera-to-world ground truth (a copy), or ``None``."""
        return None if self._poses is None else self._poses.copy()

    # -- frames ---------------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._timestamps.size)

    def __getitem__(self, index: int | slice) -> Frame | Strided:
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if step < 1:
                raise IndexError(f"{self.name}: slices must step forward, got step {step}")
            return Strided(self, step, start=start, stop=stop)
        i = self._index(index)
        return Frame(
            image=self.image(i),
            K=self._K.copy(),
            timestamp=float(self._timestamps[i]),
            pose=None if self._poses is None else self._poses[i].copy(),
            index=i,
        )

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def resized_image(self, index: int, size: tuple[int, int], interpolation: int) -> np.ndarray:
        """Frame ``index`` resized to ``size`` = ``(height, width)`` with ``cv2.resize``'s ``interpolation``.

        Sources that read files override this to resize before the conversion to RGB (cheaper).
        """
        return cv2.resize(self.image(index), (size[1], size[0]), interpolation=interpolation)

    def image(self, index: int) -> np.ndarray:
        """The ``[H, W, 3]`` uint8 RGB image of frame ``index`` (a new array)."""
        i = self._index(index)
        image = self._read_image(i)
        if image.shape != (*self._image_size, 3) or image.dtype != np.uint8:
            raise DataError(
                f"{self._describe(i)}: expected a {self._image_size[0]}x{self._image_size[1]} RGB uint8 image, "
                f"got {image.dtype} {list(image.shape)}"
            )
        return image

    def depth(self, index: int) -> np.ndarray:
        """``[H, W]`` float32 camera-z depth (m) of frame ``index``, where :attr:`has_depth`.

        Raises:
            DataError: the source has no depth ground truth (check :attr:`has_depth` first).
        """
        raise DataError(f"{self.name}: this source has no depth ground truth (has_depth is False)")

    def close(self) -> None:  # noqa: B027 (a no-op default: most sources hold no open files)
        """Release open files (a later access reopens them)."""

    def __repr__(self) -> str:
        h, w = self._image_size
        gt = self.has_ground_truth
        return f"{type(self).__name__}({self.name!r}, {len(self)} frames, {h}x{w}, ground truth: {gt})"

    @abc.abstractmethod
    def _read_image(self, index: int) -> np.ndarray:
        """Decode or render the image of frame ``index`` (already range-checked)."""

    def _describe(self, index: int) -> str:
        """How error messages name frame ``index`` (loaders override it with the file path)."""
        return f"{self.name} frame {index}"

    def _index(self, index: int) -> int:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"{self.name}: frame index must be an integer, got {type(index).__name__}")
        n = len(self)
        i = int(index) + n if index < 0 else int(index)
        if not 0 <= i < n:
            raise IndexError(f"{self.name}: frame index {index} out of range for {n} frames")
        return i


class Strided(Source):
    """Every ``stride``-th frame of ``source`` from ``start`` (inclusive) to ``stop`` (exclusive).

    Args:
        source: the source to subsample.
        stride: frame step (>= 1).
        start: first frame.
        stop: end (exclusive); ``None`` for the end of ``source``.
        name: the new source's name; default ``"<name>[start:stop:stride]"`` (the source's own name
            when nothing is dropped).
    """

    def __init__(
        self, source: Source, stride: int, *, start: int = 0, stop: int | None = None, name: str | None = None
    ) -> None:
        if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
            raise ArgumentError(f"stride: expected a positive integer, got {stride!r}")
        stop = len(source) if stop is None else min(int(stop), len(source))
        if not 0 <= start < stop:
            raise ArgumentError(f"start, stop: expected 0 <= start < stop <= {len(source)}, got {start}, {stop}")
        self.source, self.stride = source, int(stride)
        self.frames = np.arange(int(start), stop, int(stride))
        poses = source.poses
        whole = (stride, start, stop) == (1, 0, len(source))
        if name is None:
            name = source.name if whole else f"{source.name}[{start}:{stop}:{stride}]"
        super().__init__(
            name=name,
            K=source.K,
            timestamps=source.timestamps[self.frames],
            poses=None if poses is None else poses[self.frames],
            image_size=source.image_size,
        )

    @property
    def has_depth(self) -> bool:
        return self.source.has_depth

    def depth(self, index: int) -> np.ndarray:
        return self.source.depth(int(self.frames[self._index(index)]))

    def close(self) -> None:
        self.source.close()

    def _read_image(self, index: int) -> np.ndarray:
        return self.source.image(int(self.frames[index]))


class Resized(Source):
    """``source`` with images resized to ``height`` x ``width`` and K scaled to match.

    Resizing follows OpenCV's pixel-area convention (``cv2.resize``: area averaging to shrink,
    bilinear to enlarge), under which a pixel centre u maps to sx (u + 1/2) - 1/2; K is scaled with
    :func:`ltmvo.geometry.camera.scale_intrinsics` (``align_corners=False``) accordingly.

    Args:
        source: the source to resize.
        height, width: the working size.
    """

    def __init__(self, source: Source, height: int, width: int) -> None:
        height, width = int(height), int(width)
        if height < 1 or width < 1:
            raise ArgumentError(f"height, width: expected a positive size, got {height}x{width}")
        self.source = source
        src_h, src_w = source.image_size
        self.scale = (width / src_w, height / src_h)
        K = scale_intrinsics(torch.from_numpy(source.K), self.scale[0], self.scale[1], align_corners=False).numpy()
        super().__init__(
            name=source.name, K=K, timestamps=source.timestamps, poses=source.poses, image_size=(height, width)
        )

    @property
    def has_depth(self) -> bool:
        return self.source.has_depth

    def depth(self, index: int) -> np.ndarray:
        """The source's exact depth resized to the working size by nearest neighbour (no depth is
        blended across occlusion edges); evaluate against ``self.source.depth(i)`` for full resolution."""
        depth = self.source.depth(index)
        if depth.shape == self.image_size:
            return depth
        return cv2.resize(depth, (self.image_size[1], self.image_size[0]), interpolation=cv2.INTER_NEAREST)

    def close(self) -> None:
        self.source.close()

    def _read_image(self, index: int) -> np.ndarray:
        if self.source.image_size == self.image_size:
            return self.source.image(index)
        shrink = self.scale[0] < 1.0 and self.scale[1] < 1.0
        interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
        return self.source.resized_image(index, self.image_size, interpolation)


def origin_frames(source: Source) -> tuple[Source, np.ndarray]:
    """The source under every adapter of ``source``, and where each of ``source``'s frames is in it.

    Adapters hold the source they adapt as ``.source`` (:class:`Resized`, :class:`Strided`, the
    caches); only :class:`Strided` changes which frames there are.

    Returns:
        ``(origin, frames)``: the innermost source, and ``[len(source)]`` int64 indices into it.
    """
    frames = np.arange(len(source), dtype=np.int64)
    while isinstance(getattr(source, "source", None), Source):
        if isinstance(source, Strided):
            frames = source.frames[frames]
        source = source.source
    return source, frames


def frame_names(source: Source) -> list[str]:
    """Each frame's own name in its origin: the image file's stem where frames are files (KITTI's
    ``000042``, TUM's timestamp, an image folder's names), else its index there, 6 digits."""
    origin, frames = origin_frames(source)
    files = getattr(origin, "files", None)
    if files is not None:
        return [Path(files[i]).stem for i in frames]
    return [f"{i:06d}" for i in frames]
