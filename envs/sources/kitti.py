"""KITTI odometry and KITTI raw sequences as sources.

Both are read in their official layouts. Calibration, timestamps and poses are parsed when the
source is constructed, so a malformed file is reported (path and 1-based line) before any frame
is used; images are decoded when a frame is asked for.

Rectified KITTI cameras share one orientation; camera k sits at -t_k in rectified camera-0
coordinates, with t_k = K_k^-1 P_k[:, 3] from its 3x4 projection matrix P_k = K_k [I | t_k].
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from envs.sources.base import Source
from envs.sources.io import read_image, read_image_resized, read_lines, require_dir, require_file
from ltmvo.calibration import read_calib_rows
from ltmvo.errors import ArgumentError, DataError
from ltmvo.evaluation.trajectory import read_trajectory
from ltmvo.evaluation.velodyne import project_velodyne, read_velodyne_bin, velo_to_image

__all__ = ["KittiOdometry", "KittiRaw", "oxts_to_poses", "read_calib"]

#: Equatorial Earth radius (m) of the KITTI raw devkit's Mercator projection.
EARTH_RADIUS = 6378137.0


def read_calib(path: Path) -> dict[str, tuple[np.ndarray, int]]:
    """A KITTI calibration file (``key: numbers`` a line) -> ``{key: (values, 1-based line)}``.

    A file of two to four bare rows of 12 numbers, without ``key:`` (as many KITTI odometry copies
    hold ``calib.txt``), gives ``P0``, ``P1``, ... in file order. Lines whose values are not
    finite numbers are an error, except ``calib_time`` (a date), and so is a key on two lines
    (:func:`ltmvo.calibration.read_calib_rows`).
    """
    require_file(path, "calibration file")
    return read_calib_rows(path)


def _camera(camera: object) -> int:
    """``camera`` as 0-3, else an :class:`ArgumentError` naming the argument."""
    if isinstance(camera, bool) or not isinstance(camera, (int, np.integer)) or not 0 <= camera <= 3:
        raise ArgumentError(f"camera: expected 0, 1, 2 or 3, got {camera!r}")
    return int(camera)


def _drive(drive: object) -> int:
    """A KITTI raw drive number (``1`` or ``"0001"``), else an :class:`ArgumentError`."""
    text = str(drive).strip()
    if isinstance(drive, bool) or not text.isdigit() or int(text) > 9999:
        raise ArgumentError(f"drive: expected a drive number 0-9999 (e.g. 1 or '0001'), got {drive!r}")
    return int(text)


def _check_increasing(stamps: np.ndarray, lines: list[int], path: Path) -> None:
    """Strictly increasing timestamps of the used frames, else an error naming both lines."""
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if bad.size:
        earlier, later = lines[bad[0]], lines[bad[0] + 1]
        raise DataError(
            f"{path}:{later}: timestamps must increase, {float(stamps[bad[0] + 1])!r} (line {later}) "
            f"follows {float(stamps[bad[0]])!r} (line {earlier})"
        )


def _calib_matrix(calib: dict[str, tuple[np.ndarray, int]], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    if key not in calib:
        raise DataError(f"{path}: no '{key}:' row (have {', '.join(sorted(calib)) or 'none'})")
    values, line = calib[key]
    if values.size != shape[0] * shape[1]:
        raise DataError(f"{path}:{line}: {key}: expected {shape[0] * shape[1]} numbers, got {values.size}")
    return values.reshape(shape)


def _projection(P: np.ndarray, path: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """K and the camera-0-to-camera translation t of a rectified projection matrix P = K [I | t]."""
    K = P[:, :3].copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-9:
        raise DataError(f"{path}: {key}: the left 3x3 block is not a valid intrinsic matrix: {K.tolist()}")
    return K, np.linalg.solve(K, P[:, 3])


def _numbered_images(folder: Path) -> tuple[list[Path], np.ndarray]:
    files = sorted(folder.glob("*.png"))
    if not files:
        raise DataError(f"{folder}: no PNG images in the image folder")
    numbers = []
    for f in files:
        if not f.stem.isdigit():
            raise DataError(f"{f}: image names must be frame numbers (e.g. 000042.png)")
        numbers.append(int(f.stem))
    return files, np.array(numbers, dtype=np.int64)


class _ImageFiles(Source):
    """A source whose frame i is the image file ``self.files[i]`` (set by the subclass before
    ``Source.__init__``): decoded on demand, resized before the conversion to RGB, and named by its
    path in error messages."""

    files: list[Path]

    def _read_image(self, index: int) -> np.ndarray:
        return read_image(self.files[index])

    def resized_image(self, index: int, size: tuple[int, int], interpolation: int) -> np.ndarray:
        return read_image_resized(self.files[self._index(index)], self._image_size, size, interpolation)

    def _describe(self, index: int) -> str:
        return str(self.files[index])


class KittiOdometry(_ImageFiles):
    """A sequence of the KITTI odometry benchmark.

    Layout::

        ROOT/sequences/XX/image_{0,1,2,3}/NNNNNN.png   (0, 1 grey; 2, 3 colour)
        ROOT/sequences/XX/calib.txt                    labelled rows P0..P3 (maybe Tr), or bare rows
        ROOT/sequences/XX/times.txt                    seconds, one line per frame
        ROOT/poses/XX.txt                              camera-0-to-world 3x4 poses (00-10 only)

    K is the left 3x3 block of the camera's P row; grey images are replicated to 3 channels.
    Ground-truth poses (when the pose file exists) are moved from camera 0 to the chosen camera.
    Frame i is image file i in sorted order; its timestamp and pose are those of its file number.

    Args:
        root: the dataset folder (holding ``sequences/`` and maybe ``poses/``).
        sequence: e.g. ``"06"`` or ``6``.
        camera: 0-3.

    Raises:
        ArgumentError: ``camera`` is not 0-3 (before any file is read).
        DataError: a missing folder or file, or a malformed one: a binary or non-UTF-8 text file, a
            calibration key on two lines, a timestamp that is not a finite number or does not
            increase (file and 1-based lines named).
    """

    def __init__(self, root: str | Path, sequence: str | int, camera: int = 2) -> None:
        camera = _camera(camera)
        root = require_dir(Path(root), "KITTI odometry root")
        seq = f"{sequence:02d}" if isinstance(sequence, (int, np.integer)) else str(sequence)
        seq_dir = require_dir(root / "sequences" / seq, f"sequence {seq}")
        image_dir = require_dir(seq_dir / f"image_{camera}", f"image folder of camera {camera}")
        self.files, numbers = _numbered_images(image_dir)

        calib_path = seq_dir / "calib.txt"
        calib = read_calib(calib_path)
        K, t_cam = _projection(_calib_matrix(calib, f"P{camera}", (3, 4), calib_path), calib_path, f"P{camera}")
        _, t_ref = _projection(_calib_matrix(calib, "P0", (3, 4), calib_path), calib_path, "P0")

        times_path = require_file(seq_dir / "times.txt", "timestamps file")
        times: list[float] = []
        lines: list[int] = []
        for number, text in read_lines(times_path):
            try:
                times.append(float(text))
            except ValueError:
                raise DataError(f"{times_path}:{number}: expected one number (seconds), got {text!r}") from None
            if not np.isfinite(times[-1]):
                raise DataError(f"{times_path}:{number}: expected a finite time in seconds, got {text!r}")
            lines.append(number)
        if len(times) <= numbers.max():
            raise DataError(f"{times_path}: {len(times)} timestamps, but the images go up to frame {numbers.max()}")
        stamps = np.array(times)[numbers]
        _check_increasing(stamps, [lines[i] for i in numbers], times_path)

        poses = None
        pose_path = root / "poses" / f"{seq}.txt"
        if pose_path.is_file():
            cam0, _ = read_trajectory(pose_path, "kitti")
            if cam0.shape[0] <= numbers.max():
                raise DataError(f"{pose_path}: fewer poses ({cam0.shape[0]}) than frames (up to frame {numbers.max()})")
            offset = np.eye(4)
            offset[:3, 3] = -(t_cam - t_ref)  # camera k's centre in camera-0 coordinates
            poses = cam0[numbers] @ offset
        first = read_image(self.files[0])
        super().__init__(
            name=f"kitti-odometry-{seq}-cam{camera}", K=K, timestamps=stamps, poses=poses, image_size=first.shape[:2]
        )


def _parse_stamp(text: str, path: Path, line: int) -> tuple[int, float]:
    """``YYYY-MM-DD HH:MM:SS.fffffffff`` -> (day number, seconds of the day), nanoseconds kept."""
    try:
        day, clock = text.split()
        hours, minutes, seconds = clock.split(":")
        seconds_of_day = int(hours) * 3600 + int(minutes) * 60 + float(seconds)
        if not np.isfinite(seconds_of_day):
            raise ValueError(seconds)
        return _dt.date.fromisoformat(day).toordinal(), seconds_of_day
    except ValueError:
        example = "2011-09-26 13:02:25.964389445"
        raise DataError(f"{path}:{line}: expected a timestamp like '{example}', got {text!r}") from None


def _read_stamps(path: Path) -> tuple[np.ndarray, list[int]]:
    require_file(path, "timestamps file")
    days, secs, lines = [], [], []
    for number, text in read_lines(path):
        day, sec = _parse_stamp(text, path, number)
        days.append(day)
        secs.append(sec)
        lines.append(number)
    if not days:
        raise DataError(f"{path}: no timestamps")
    days_a = np.array(days)
    return (days_a - days_a[0]) * 86400.0 + (np.array(secs) - secs[0]), lines


def _rigid(calib: dict[str, tuple[np.ndarray, int]], path: Path) -> np.ndarray:
    """4x4 transform from the ``R:`` and ``T:`` rows of a KITTI raw rigid calibration file."""
    T = np.eye(4)
    T[:3, :3] = _calib_matrix(calib, "R", (3, 3), path)
    T[:3, 3] = _calib_matrix(calib, "T", (3, 1), path)[:, 0]
    return T


def oxts_to_poses(oxts: np.ndarray) -> np.ndarray:
    """IMU-to-world poses ``[N, 4, 4]`` from OXTS packets ``[N, >= 6]`` (lat, lon, alt, roll, pitch, yaw).

    The KITTI raw devkit's ``convertOxtsToPose``: a Mercator projection with the scale of the first
    packet's latitude, R = Rz(yaw) Ry(pitch) Rx(roll), and everything expressed relative to the
    first pose (which becomes the identity).
    """
    lat, lon, alt, roll, pitch, yaw = (oxts[:, k] for k in range(6))
    scale = np.cos(np.radians(lat[0]))
    t = np.stack(
        [
            scale * np.radians(lon) * EARTH_RADIUS,
            scale * EARTH_RADIUS * np.log(np.tan(np.radians(90.0 + lat) / 2.0)),
            alt,
        ],
        -1,
    )
    c, s = np.cos, np.sin
    one, zero = np.ones_like(roll), np.zeros_like(roll)
    rx = np.stack(
        [
            np.stack([one, zero, zero], -1),
            np.stack([zero, c(roll), -s(roll)], -1),
            np.stack([zero, s(roll), c(roll)], -1),
        ],
        -2,
    )
    ry = np.stack(
        [
            np.stack([c(pitch), zero, s(pitch)], -1),
            np.stack([zero, one, zero], -1),
            np.stack([-s(pitch), zero, c(pitch)], -1),
        ],
        -2,
    )
    rz = np.stack(
        [np.stack([c(yaw), -s(yaw), zero], -1), np.stack([s(yaw), c(yaw), zero], -1), np.stack([zero, zero, one], -1)],
        -2,
    )
    poses = np.zeros((oxts.shape[0], 4, 4))
    poses[:, :3, :3] = rz @ ry @ rx
    poses[:, :3, 3] = t
    poses[:, 3, 3] = 1.0
    return np.linalg.inv(poses[0]) @ poses


class KittiRaw(_ImageFiles):
    """A synchronised drive of the KITTI raw dataset, with ground truth from OXTS when present.

    Layout::

        ROOT/DATE/calib_cam_to_cam.txt                 P_rect_0k, R_rect_00, S_rect_0k
        ROOT/DATE/calib_imu_to_velo.txt, calib_velo_to_cam.txt   (needed with OXTS)
        ROOT/DATE/DATE_drive_XXXX_sync/image_0k/data/NNNNNNNNNN.png
        ROOT/DATE/DATE_drive_XXXX_sync/image_0k/timestamps.txt
        ROOT/DATE/DATE_drive_XXXX_sync/oxts/data/NNNNNNNNNN.txt  (optional)

    Poses: the OXTS packets give IMU-to-world poses (:func:`oxts_to_poses`); the camera's pose is
    T_w_imu inv(T_imu_cam), with T_imu_cam = [I | t_k] R_rect_00 T_velo_cam T_imu_velo (the raw
    devkit's chain into rectified camera k), re-expressed so that the first camera pose is I.

    Args:
        root: the folder holding the date folders.
        date: e.g. ``"2011_09_26"``.
        drive: e.g. ``1`` or ``"0001"``.
        camera: 0-3 (0, 1 grey; 2, 3 colour).

    Raises:
        ArgumentError: ``camera`` is not 0-3 or ``drive`` not a drive number (before any file is read).
        DataError: a missing folder or file, or a malformed one (as :class:`KittiOdometry`).
    """

    def __init__(self, root: str | Path, date: str, drive: int | str, camera: int = 2) -> None:
        camera = _camera(camera)
        root = require_dir(Path(root), "KITTI raw root")
        date_dir = require_dir(root / date, f"date folder {date}")
        drive = _drive(drive)
        drive_name = f"{date}_drive_{drive:04d}_sync"
        drive_dir = require_dir(date_dir / drive_name, f"drive folder {drive_name}")
        cam_dir = require_dir(drive_dir / f"image_{camera:02d}", f"image folder of camera {camera}")
        self.files, numbers = _numbered_images(require_dir(cam_dir / "data", "image data folder"))

        stamp_path = cam_dir / "timestamps.txt"
        stamps_all, lines = _read_stamps(stamp_path)
        if stamps_all.size <= numbers.max():
            raise DataError(
                f"{stamp_path}: {stamps_all.size} timestamps, but the images go up to frame {numbers.max()}"
            )
        stamps = stamps_all[numbers]
        _check_increasing(stamps, [lines[i] for i in numbers], stamp_path)

        cam_path = date_dir / "calib_cam_to_cam.txt"
        calib = read_calib(cam_path)
        K, t_cam = _projection(
            _calib_matrix(calib, f"P_rect_{camera:02d}", (3, 4), cam_path), cam_path, f"P_rect_{camera:02d}"
        )
        _, t_ref = _projection(_calib_matrix(calib, "P_rect_00", (3, 4), cam_path), cam_path, "P_rect_00")
        first = read_image(self.files[0])
        size_key = f"S_rect_{camera:02d}"
        if size_key in calib:
            width, height = calib[size_key][0][:2]
            if (int(round(height)), int(round(width))) != first.shape[:2]:
                raise DataError(
                    f"{cam_path}:{calib[size_key][1]}: {size_key} says {int(width)}x{int(height)}, but "
                    f"{self.files[0]} is {first.shape[1]}x{first.shape[0]}"
                )

        poses = None
        oxts_dir = drive_dir / "oxts" / "data"
        if oxts_dir.is_dir():
            packets = []
            for number in numbers:
                path = oxts_dir / f"{number:010d}.txt"
                if not path.is_file():
                    raise DataError(f"{path}: fewer poses than frames: no OXTS packet for image {number:010d}")
                rows = list(read_lines(path))
                try:
                    values = [float(v) for v in rows[0][1].split()] if rows else []
                except ValueError:
                    raise DataError(f"{path}:{rows[0][0]}: not a list of numbers") from None
                if len(values) < 6 or not np.isfinite(values[:6]).all():
                    raise DataError(f"{path}:{rows[0][0] if rows else 1}: expected an OXTS packet of 30 numbers")
                packets.append(values[:6])
            rect = np.eye(4)
            rect[:3, :3] = _calib_matrix(calib, "R_rect_00", (3, 3), cam_path)
            to_cam = np.eye(4)
            to_cam[:3, 3] = t_cam - t_ref
            imu_path, velo_path = date_dir / "calib_imu_to_velo.txt", date_dir / "calib_velo_to_cam.txt"
            velo_to_cam, imu_to_velo = _rigid(read_calib(velo_path), velo_path), _rigid(read_calib(imu_path), imu_path)
            imu_to_cam = to_cam @ rect @ velo_to_cam @ imu_to_velo
            cams = oxts_to_poses(np.array(packets)) @ np.linalg.inv(imu_to_cam)
            poses = np.linalg.inv(cams[0]) @ cams
        super().__init__(
            name=f"kitti-raw-{date}-{drive:04d}-cam{camera}",
            K=K,
            timestamps=stamps,
            poses=poses,
            image_size=first.shape[:2],
        )
        # Depth ground truth from the velodyne scans, when every frame has one (read lazily).
        velo_dir = drive_dir / "velodyne_points" / "data"
        self._scans = [velo_dir / f"{number:010d}.bin" for number in numbers]
        self._date_dir, self._camera = date_dir, camera
        self._velo_to_image = None

    @property
    def has_depth(self) -> bool:
        """Whether every frame has a velodyne scan (projected ground truth, sparse: 0 = none)."""
        return all(path.is_file() for path in self._scans)

    def depth(self, index: int) -> np.ndarray:
        """Sparse depth of frame ``index`` from its velodyne scan, as the KITTI raw devkit projects it
        (nearest point per pixel, 0 where none): ``[H, W]`` float32 metres."""
        path = self._scans[self._index(index)]
        if not path.is_file():
            raise DataError(f"{path}: no velodyne scan for frame {index}")
        if self._velo_to_image is None:
            self._velo_to_image = velo_to_image(self._date_dir, self._camera)[0]
        return project_velodyne(read_velodyne_bin(path), self._velo_to_image, self.image_size)
