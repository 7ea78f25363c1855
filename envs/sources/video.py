"""Any video file OpenCV can decode, as a source without ground truth."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from envs.sources.base import Source, check_intrinsics
from envs.sources.io import require_file, to_rgb
from ltmvo.errors import ArgumentError, DataError

__all__ = ["VideoFile", "jpeg_size"]


def _field_of_view(fov_deg: object) -> float:
    """``fov_deg`` as a float in (0, 180) degrees, else an :class:`ArgumentError` naming it."""
    value = float(fov_deg) if isinstance(fov_deg, (int, float, np.integer, np.floating)) else math.nan
    if isinstance(fov_deg, bool) or not 0.0 < value < 180.0:
        raise ArgumentError(f"fov_deg: expected a horizontal field of view in (0, 180) degrees, got {fov_deg!r}")
    return value


def _is_text(path: Path) -> bool:
    """Whether the start of ``path`` is printable UTF-8 text (a video's container is binary)."""
    with open(path, "rb") as handle:
        head = handle.read(1 << 16)
    if not head or b"\0" in head:
        return False
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as error:
        if error.start < len(head) - 3:  # not a character cut at the end of the sample
            return False
        text = head[: error.start].decode("utf-8")
    return all(char.isprintable() or char in "\t\n\r\f\x1b" for char in text)


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """``(height, width)`` from a JPEG's start-of-frame marker; None for data that is not a JPEG."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF or marker == 0x01 or 0xD0 <= marker <= 0xD8:  # fill byte, markers without length
            i += 1 if marker == 0xFF else 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 5 : i + 7], "big"), int.from_bytes(data[i + 7 : i + 9], "big")
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return None


def _frame_ranges(frames: list[int]) -> str:
    """``[6, 7, 8, 11]`` as ``"frames 6-8, 11"``."""
    runs: list[list[int]] = []
    for frame in frames:
        if runs and frame == runs[-1][1] + 1:
            runs[-1][1] = frame
        else:
            runs.append([frame, frame])
    return "frames " + ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


class VideoFile(Source):
    """The frames of a video file; no ground truth.

    The file is scanned once when the source is made (frame count and timestamps: container
    counts are often wrong). Frames are decoded sequentially; asking for an earlier frame than the
    last one reopens the file, so read in order where you can (the env and datasets do).

    Timestamps are the decoder's presentation times when they increase, else frame / fps.

    Args:
        path: the video file.
        K: ``[3, 3]`` intrinsics in pixels of the video's frames.
        fov_deg: horizontal field of view in degrees, instead of ``K`` (square pixels, principal
            point at the centre); checked before the file is opened.

    A text file is refused before FFmpeg reads it (it would show the text as frames), and so is a
    Motion-JPEG video whose frame size changes (OpenCV stretches every frame to the first one's
    size); in other codecs a frame that OpenCV decodes at another size than the first is refused
    when it is read, and one that OpenCV itself scales to the first frame's size goes unseen.

    Raises:
        ArgumentError: neither or both of ``K`` and ``fov_deg``, or ``fov_deg`` outside (0, 180).
        DataError: a missing file, a text file, one OpenCV cannot open or decode, a Motion-JPEG
            video whose frame size changes (the frames named), or intrinsics no camera of its
            frames has.
    """

    def __init__(self, path: str | Path, K: np.ndarray | None = None, fov_deg: float | None = None) -> None:
        if (K is None) == (fov_deg is None):
            raise ArgumentError(
                "VideoFile needs the camera intrinsics: pass exactly one of K (3x3, in pixels of the frames) "
                "or fov_deg (horizontal field of view)"
            )
        if fov_deg is not None:
            fov_deg = _field_of_view(fov_deg)
        self.path = require_file(Path(path), "video file")
        if _is_text(self.path):
            raise DataError(f"{self.path}: a text file, not a video (FFmpeg would show its text as frames)")
        cap = self._open()
        fps, fourcc = cap.get(cv2.CAP_PROP_FPS), cap.get(cv2.CAP_PROP_FOURCC)
        width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        positions = []
        while cap.grab():
            positions.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)
        cap.release()
        if not positions:
            raise DataError(f"{self.path}: no frames could be decoded")
        stamps = np.array(positions)
        if stamps.size > 1 and not np.all(np.diff(stamps) > 0):
            rate = fps if fps and fps > 0 else 30.0
            stamps = np.arange(stamps.size) / rate
        if int(fourcc) == cv2.VideoWriter_fourcc(*"MJPG"):
            self._check_frame_sizes((height, width))
        if K is None:
            f = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
            K = np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])
        self._cap: cv2.VideoCapture | None = None
        self._next = 0
        # the last decoded frame: a frame read twice in a row (predict streams it at the working
        # size, then searches the road in it at its own) is decoded once, not from the start again
        self._last: tuple[int, np.ndarray] | None = None
        super().__init__(name=f"video-{self.path.stem}", K=K, timestamps=stamps, poses=None, image_size=(height, width))
        check_intrinsics(self.name, self.K, self.image_size)

    def _check_frame_sizes(self, size: tuple[int, int]) -> None:
        """Refuse a Motion-JPEG video whose frames are not all ``size`` (OpenCV would stretch them)."""
        cap = self._open()
        sizes = []
        if cap.set(cv2.CAP_PROP_FORMAT, -1):  # the undecoded packets: one JPEG each
            while True:
                ok, packet = cap.read()
                if not ok or packet is None:
                    break
                sizes.append(jpeg_size(packet.tobytes()))
        cap.release()
        other = [i for i, found in enumerate(sizes) if found is not None and found != size]
        if other:
            height, width = sizes[other[0]]
            raise DataError(
                f"{self.path}: the frame size changes within the video: {_frame_ranges(other)} are not "
                f"{size[1]}x{size[0]} like frame 0 (frame {other[0]} is {width}x{height}), and would be stretched "
                "to it; cut the video where its size changes"
            )

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise DataError(f"{self.path}: OpenCV cannot open this video file")
        return cap

    def _read_image(self, index: int) -> np.ndarray:
        if self._last is not None and self._last[0] == index:
            return self._last[1].copy()
        if self._cap is None or index < self._next:
            self.close()
            self._cap, self._next = self._open(), 0
        while self._next < index:
            if not self._cap.grab():
                raise DataError(f"{self.path}: the video ended before frame {index}")
            self._next += 1
        ok, frame = self._cap.read()
        if not ok or frame is None:
            raise DataError(f"{self.path}: could not decode frame {index}")
        self._next += 1
        if frame.shape[:2] != self.image_size:  # a decoder that gives a frame its own size
            height, width = self.image_size
            raise DataError(
                f"{self.path}: the frame size changes within the video: frame {index} is "
                f"{frame.shape[1]}x{frame.shape[0]}, frame 0 {width}x{height}; cut the video where its size changes"
            )
        image = to_rgb(frame, f"{self.path} frame {index}")
        self._last = (index, image)
        return image.copy()

    def _describe(self, index: int) -> str:
        return f"{self.path} frame {index}"

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap, self._next = None, 0

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        # an open capture cannot be pickled; it reopens lazily (and the last frame is not carried)
        state["_cap"], state["_next"], state["_last"] = None, 0, None
        return state
