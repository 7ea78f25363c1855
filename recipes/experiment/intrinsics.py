"""The camera intrinsics of a video or an image folder, from ``--K``, ``--calib`` or ``--fov-deg``.

- ``--K fx,fy,cx,cy``: in pixels of the frames as stored (before any resizing); pixel centres at
  integer coordinates (u = column, v = row).
- ``--calib FILE``: a KITTI ``calib.txt`` (the left 3x3 block of its ``P{camera}`` row, ``P2`` by
  default, or of ``P_rect_0{camera}`` in a raw ``calib_cam_to_cam.txt``; a file of two to four
  bare rows of 12 numbers, P0 first, as many KITTI copies hold it, is read as P0, P1, ...), or an OpenCV
  ``.yaml``/``.yml``/``.xml``/``.json`` file as ``cv2.FileStorage`` writes it, whose
  ``camera_matrix`` (else ``K``) node is the 3x3 matrix (an ``opencv-matrix``, or a map with
  ``data``, as ROS camera files hold it).
- ``--fov-deg``: the horizontal field of view; square pixels, principal point at the centre.

Exactly one of them describes a video or an image folder; the datasets bring their own
calibration. Every bad value is an :class:`~ltmvo.errors.ArgumentError` whose message starts
with the flag.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ltmvo.errors import ArgumentError, LtmvoError

__all__ = ["OPENCV_SUFFIXES", "Intrinsics", "intrinsics_matrix", "parse_K", "read_calib_K", "resolve_intrinsics"]

OPENCV_SUFFIXES = (".yaml", ".yml", ".xml", ".json")
_OPENCV_NODES = ("camera_matrix", "K")
# No intrinsic of a real frame comes near this many pixels; the source checks K against its frame size.
MAX_PIXELS = 1e6


@dataclass(frozen=True)
class Intrinsics:
    """The camera of a video or image folder: a K in pixels of its frames, or a field of view.

    Attributes:
        flag: the option it came from (``--K``, ``--calib`` or ``--fov-deg``).
        K: ``[3, 3]`` float64 intrinsics, or None with ``fov_deg``.
        fov_deg: horizontal field of view in degrees, or None with ``K``.
    """

    flag: str
    K: np.ndarray | None = None
    fov_deg: float | None = None

    def source_kwargs(self) -> dict[str, Any]:
        """``K=`` or ``fov_deg=``, as :class:`~envs.sources.VideoFile` and
        :class:`~envs.sources.ImageFolder` take them."""
        return {"K": self.K} if self.K is not None else {"fov_deg": self.fov_deg}


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float, flag: str) -> np.ndarray:
    """``[3, 3]`` float64 K; finite values up to ``MAX_PIXELS`` and positive focal lengths, else an
    ArgumentError naming ``flag`` (the source checks K against its frame size)."""
    values = (fx, fy, cx, cy)
    if not all(math.isfinite(v) for v in values):
        raise ArgumentError(f"{flag}: expected finite numbers, got fx={fx}, fy={fy}, cx={cx}, cy={cy}")
    if fx <= 0 or fy <= 0:
        raise ArgumentError(f"{flag}: the focal lengths must be positive, got fx={fx}, fy={fy}")
    if max(fx, fy, abs(cx), abs(cy)) > MAX_PIXELS:
        raise ArgumentError(
            f"{flag}: expected pixel values up to {MAX_PIXELS:g}, got fx={fx:g}, fy={fy:g}, cx={cx:g}, cy={cy:g}"
        )
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def parse_K(text: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` (commas or spaces) -> ``[3, 3]`` float64 K."""
    parts = str(text).replace(",", " ").split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4:
        raise ArgumentError(f"--K: expected four numbers fx,fy,cx,cy (pixels), got {text!r}")
    return intrinsics_matrix(*values, flag="--K")


def _checked(K: Any, where: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ArgumentError(f"--calib {where}: expected a 3x3 camera matrix, got shape {list(K.shape)}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise ArgumentError(f"--calib {where}: not an intrinsic matrix (last row 0 0 1, no K[1,0]): {K.tolist()}")
    matrix = intrinsics_matrix(K[0, 0], K[1, 1], K[0, 2], K[1, 2], flag=f"--calib {where}")
    matrix[0, 1] = K[0, 1]  # a skew, where the calibration has one
    return matrix


def _node_matrix(node: Any) -> np.ndarray | None:
    """An ``opencv-matrix`` node, or a map whose ``data`` lists the 9 values (ROS camera files)."""
    if not node.isMap():
        return None
    if not node.getNode("dt").empty():
        return node.mat()
    data = node.getNode("data")
    if not data.isSeq():
        return None
    values = np.array([data.at(i).real() for i in range(data.size())])
    return values.reshape(3, 3) if values.size == 9 else values


def _opencv_K(path: Path) -> np.ndarray:
    import cv2

    def unreadable(error: Exception) -> ArgumentError:
        detail = re.sub(r"^OpenCV\([^)]*\) \S+: ", "", str(error).strip().splitlines()[-1])
        return ArgumentError(f"--calib {path}: not a file OpenCV's FileStorage reads ({detail})")

    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as error:  # a parse error surfaces as either, by OpenCV version
        raise unreadable(error.__cause__ or error) from None
    try:
        if not storage.isOpened():
            raise ArgumentError(f"--calib {path}: OpenCV's FileStorage cannot open it")
        for name in _OPENCV_NODES:
            node = storage.getNode(name)
            if node.empty():
                continue
            try:
                matrix = _node_matrix(node)
            except cv2.error as error:
                raise unreadable(error) from None
            if matrix is None:
                raise ArgumentError(f"--calib {path}: the {name!r} node is not a matrix")
            return _checked(matrix, f"{path} ({name})")
    finally:
        storage.release()
    raise ArgumentError(f"--calib {path}: no {' or '.join(repr(n) for n in _OPENCV_NODES)} node")


def _kitti_K(path: Path, camera: int) -> np.ndarray:
    # ltmvo.calibration, not envs.sources: a bad file is reported before torch is imported
    from ltmvo.calibration import read_calib_rows

    try:
        rows = read_calib_rows(path)
    except LtmvoError as error:
        raise ArgumentError(f"--calib {error}") from None
    for key in (f"P{camera}", f"P_rect_{camera:02d}"):
        if key in rows:
            values, line = rows[key]
            if values.size != 12:
                raise ArgumentError(f"--calib {path}:{line}: {key}: expected 12 numbers (3x4), got {values.size}")
            return _checked(values.reshape(3, 4)[:, :3], f"{path}:{line} ({key})")
    have = ", ".join(sorted(rows)) or "none"
    raise ArgumentError(f"--calib {path}: no 'P{camera}:' row for --camera {camera} (have {have})")


def read_calib_K(path: str | Path, camera: int = 2) -> np.ndarray:
    """The ``[3, 3]`` K of a calibration file: OpenCV FileStorage by suffix, else KITTI text."""
    path = Path(path)
    if not path.is_file():
        raise ArgumentError(f"--calib: {path} is not a file")
    return _opencv_K(path) if path.suffix.lower() in OPENCV_SUFFIXES else _kitti_K(path, camera)


def resolve_intrinsics(
    kind: str, *, K: str | None, calib: str | None, fov_deg: float | None, camera: int = 2
) -> Intrinsics | None:
    """The intrinsics the flags give for a ``kind`` of source (``--data``).

    Returns:
        The :class:`Intrinsics` of a video or image folder (``kind == "video"``); None for the
        datasets, whose calibration comes with them.

    Raises:
        ArgumentError: not exactly one flag for a video, any flag for a dataset, or a bad value.
    """
    given = [flag for flag, value in (("--K", K), ("--calib", calib), ("--fov-deg", fov_deg)) if value is not None]
    if kind != "video":
        if given:
            raise ArgumentError(f"{given[0]}: --data {kind} brings its own calibration (the flag is for --data video)")
        return None
    if not given:
        raise ArgumentError(
            "--data video needs the camera intrinsics: one of --K fx,fy,cx,cy, --calib FILE or --fov-deg DEG"
        )
    if len(given) > 1:
        raise ArgumentError(f"{given[1]}: give one of --K, --calib and --fov-deg, not {' and '.join(given)}")
    if K is not None:
        return Intrinsics("--K", K=parse_K(K))
    if calib is not None:
        return Intrinsics("--calib", K=read_calib_K(calib, camera))
    if not (math.isfinite(fov_deg) and 0.0 < fov_deg < 180.0):
        raise ArgumentError(f"--fov-deg: expected an angle in (0, 180) degrees, got {fov_deg}")
    return Intrinsics("--fov-deg", fov_deg=float(fov_deg))
