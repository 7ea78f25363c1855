"""TUM RGB-D sequences as sources (the colour camera, ground truth from motion capture)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from envs.sources.base import Source
from envs.sources.io import read_image, read_lines, require_dir, require_file
from ltmvo.errors import ArgumentError, DataError
from ltmvo.evaluation.trajectory import associate, read_trajectory

__all__ = ["TUM_CAMERAS", "TumRgbd"]

#: Colour-camera intrinsics (fx, fy, cx, cy) and distortion (k1, k2, p1, p2, k3) of the three
#: Freiburg sensors, as calibrated for ORB-SLAM2 (``Examples/Monocular/TUM{1,2,3}.yaml``).
TUM_CAMERAS: dict[str, tuple[tuple[float, float, float, float], tuple[float, ...]]] = {
    "fr1": ((517.306408, 516.469215, 318.643040, 255.313989), (0.262383, -0.953104, -0.005358, 0.002628, 1.163314)),
    "fr2": ((520.908620, 521.007327, 325.141442, 249.701764), (0.231222, -0.784899, -0.003257, -0.000105, 0.917205)),
    "fr3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}


def _camera_from_name(name: str) -> str | None:
    lowered = name.lower()
    for key, spelled in (("fr1", "freiburg1"), ("fr2", "freiburg2"), ("fr3", "freiburg3")):
        if spelled in lowered or key in lowered:
            return key
    return None


class TumRgbd(Source):
    """A TUM RGB-D sequence: the RGB images of ``rgb.txt`` with ``groundtruth.txt`` poses.

    Each RGB timestamp is matched to a ground-truth pose as the benchmark's ``associate.py`` does
    (pairs closer than ``max_diff``, accepted greedily one-to-one); frames without a match are
    left out, so every frame of the source has ground truth. Without ``groundtruth.txt`` all RGB
    frames are kept and there is no ground truth. Poses are the colour camera's optical centre in
    the motion-capture world (camera-to-world, quaternions ``qx qy qz qw``).

    Intrinsics come from the sequence's sensor, recognised in the folder name (``freiburg1``/
    ``fr1`` ...), unless ``K`` is given; with the sensor's values the images are undistorted (the
    fr1/fr2 colour cameras have radial distortion) so that K describes a pinhole camera.

    Args:
        root: the sequence folder (``rgb.txt``, ``rgb/``, maybe ``groundtruth.txt``).
        K: ``[3, 3]`` intrinsics, overriding the sensor's (then no undistortion unless
            ``distortion`` is given).
        distortion: OpenCV distortion coefficients (k1, k2, p1, p2[, k3]) to undo.
        undistort: whether to undistort with the sensor's coefficients when K is not given.
        max_diff: association tolerance in seconds.
    """

    def __init__(
        self,
        root: str | Path,
        K: np.ndarray | None = None,
        *,
        distortion: Sequence[float] | None = None,
        undistort: bool = True,
        max_diff: float = 0.02,
    ) -> None:
        if isinstance(max_diff, bool) or not isinstance(max_diff, (int, float)) or not 0 < max_diff < math.inf:
            raise ArgumentError(f"max_diff: expected a positive number of seconds, got {max_diff!r}")
        root = require_dir(Path(root), "TUM RGB-D sequence folder")
        rgb_path = require_file(root / "rgb.txt", "rgb.txt")
        files, stamps = _read_rgb_list(root, rgb_path)

        poses = None
        gt_path = root / "groundtruth.txt"
        if gt_path.is_file():
            gt_poses, gt_stamps = _read_groundtruth(gt_path)
            idx_gt, idx_rgb = associate(gt_stamps, stamps, max_diff=max_diff)
            if idx_rgb.size == 0:
                raise DataError(f"{gt_path}: no ground-truth pose within {max_diff} s of any image of {rgb_path}")
            order = np.argsort(idx_rgb)
            idx_gt, idx_rgb = idx_gt[order], idx_rgb[order]
            files = [files[i] for i in idx_rgb]
            stamps, poses = stamps[idx_rgb], gt_poses[idx_gt]
        self.files = files

        first = read_image(files[0])
        height, width = first.shape[:2]
        coeffs = None if distortion is None else np.array(distortion, dtype=np.float64)
        if K is None:
            sensor = _camera_from_name(root.name)
            if sensor is None:
                raise DataError(f"{root}: cannot tell the sensor (freiburg1/2/3) from the folder name; pass K")
            (fx, fy, cx, cy), sensor_coeffs = TUM_CAMERAS[sensor]
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
            if coeffs is None and undistort and any(sensor_coeffs):
                coeffs = np.array(sensor_coeffs)
        K = np.array(K, dtype=np.float64)
        self._maps = None
        if coeffs is not None and np.any(coeffs):
            # Undistorted images keep the same K (the pinhole camera the calibration describes).
            self._maps = cv2.initUndistortRectifyMap(K, coeffs, None, K, (width, height), cv2.CV_32FC1)
        super().__init__(name=f"tum-{root.name}", K=K, timestamps=stamps, poses=poses, image_size=(height, width))

    def _read_image(self, index: int) -> np.ndarray:
        image = read_image(self.files[index])
        if self._maps is not None and image.shape[:2] == self.image_size:
            image = cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return image

    def _describe(self, index: int) -> str:
        return str(self.files[index])


def _read_rgb_list(root: Path, path: Path) -> tuple[list[Path], np.ndarray]:
    """The images and timestamps of ``rgb.txt`` (``timestamp filename`` a line, ``#`` comments).

    Timestamps must increase strictly and no image may be listed twice; a line repeated exactly
    is dropped with a warning. Errors name the file and the lines.
    """
    stamps: list[float] = []
    files: list[Path] = []
    lines: list[int] = []
    listed: dict[str, int] = {}
    for number, text in read_lines(path, comment="#"):
        fields = text.split()
        if len(fields) != 2:
            raise DataError(f"{path}:{number}: expected 'timestamp filename', got {text!r}")
        try:
            stamp = float(fields[0])
        except ValueError:
            raise DataError(f"{path}:{number}: not a timestamp: {fields[0]!r}") from None
        if not np.isfinite(stamp):
            raise DataError(f"{path}:{number}: expected a finite timestamp, got {fields[0]!r}")
        if stamps and stamp == stamps[-1] and root / fields[1] == files[-1]:
            warnings.warn(f"{path}:{number}: repeats line {lines[-1]} exactly; the repetition is dropped", stacklevel=3)
            continue
        if stamps and stamp == stamps[-1]:
            raise DataError(
                f"{path}:{number}: timestamp {fields[0]} is also on line {lines[-1]}, with another image "
                f"({files[-1].name} there, {fields[1]} here)"
            )
        if stamps and stamp < stamps[-1]:
            raise DataError(
                f"{path}:{number}: timestamps must increase, {stamp!r} (line {number}) "
                f"follows {stamps[-1]!r} (line {lines[-1]})"
            )
        if fields[1] in listed:
            raise DataError(f"{path}:{number}: image {fields[1]} is also listed on line {listed[fields[1]]}")
        image = root / fields[1]
        if not image.is_file():
            raise DataError(f"{path}:{number}: image {image} not found")
        listed[fields[1]] = number
        stamps.append(stamp)
        files.append(image)
        lines.append(number)
    if not files:
        raise DataError(f"{path}: no images listed")
    return files, np.array(stamps)


def _read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``[M, 4, 4]`` and strictly increasing stamps ``[M]`` of a TUM ``groundtruth.txt``.

    The trajectory reader handles a repeated timestamp (a contradiction is an error naming both
    lines, a repeat of the same pose is dropped with a warning); stamps out of order are an error
    naming both lines.
    """
    poses, stamps = read_trajectory(path, "tum")
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if not bad.size:
        return poses, stamps
    # Find the lines again (only now: the reader does not return them): the first line of each
    # stamp, as the reader keeps it, and the first one earlier than its predecessor.
    seen: set[float] = set()
    previous: tuple[float, int] | None = None
    for number, text in read_lines(path, comment="#"):
        stamp = float(text.replace(",", " ").split()[0])  # the reader has parsed every line
        if stamp in seen:
            continue
        seen.add(stamp)
        if previous is not None and stamp < previous[0]:
            raise DataError(
                f"{path}:{number}: timestamps must increase, {stamp!r} (line {number}) "
                f"follows {previous[0]!r} (line {previous[1]})"
            )
        previous = (stamp, number)
    raise DataError(
        f"{path}: timestamps must increase, {float(stamps[bad[0] + 1])!r} follows {float(stamps[bad[0]])!r}"
    )
