"""Depth ground truth from KITTI raw velodyne scans, projected as the KITTI raw devkit does.

A velodyne point X_velo (metres; x forward, y left, z up) reaches rectified camera k's image as

    [u z, v z, z]^T = P_rect_0k @ R_rect_00 @ T_velo_cam @ [X_velo, 1]^T

with ``T_velo_cam = [R | T]`` from ``calib_velo_to_cam.txt`` (velodyne -> unrectified camera 0),
``R_rect_00`` (padded to 4x4) rotating camera 0 into the rectified frame and ``P_rect_0k`` the
3x4 projection of camera k (its last column holds the stereo baseline), all from the date
folder's ``calib_cam_to_cam.txt``. The depth written at a pixel is z, the third homogeneous
coordinate: the rectified camera's z plus P_rect_0k's tiny z offset, as the reference code keeps.

Pixel placement follows the code that made the published Eigen-split ground truth (Monodepth2's
``generate_depth_map``, itself matching the MATLAB devkit): column ``round(u) - 1``, row
``round(v) - 1``, the -1 coming from MATLAB's 1-based indexing. ``devkit_offset=False`` puts the
point at ``round(u), round(v)`` instead, the 0-based, pixel-centres-at-integers convention of
``ltmvo.geometry``. Points behind the lidar (x_velo < 0) and behind the camera (z <= 0) are
dropped, points outside the image too, and where several points land on one pixel the nearest wins.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltmvo.calibration import read_calib_rows
from ltmvo.errors import DataError, ShapeError

__all__ = [
    "project_velodyne",
    "read_calib_file",
    "read_calib_rows",
    "read_velodyne_bin",
    "velo_to_image",
    "velodyne_depth_map",
]


def read_velodyne_bin(path: str | Path) -> np.ndarray:
    """Read one KITTI velodyne scan (``velodyne_points/data/XXXXXXXXXX.bin``).

    Args:
        path: the .bin file: little-endian float32 records (x, y, z, reflectance).

    Returns:
        [N, 4] float32: x, y, z in metres in the velodyne frame, reflectance in [0, 1].

    Raises:
        FileNotFoundError: no such file.
        DataError: the size is not a multiple of 16 bytes (a truncated download).
    """
    path = Path(path)
    size = path.stat().st_size
    if size % 16:
        raise DataError(f"{path}: {size} bytes is not a multiple of 16 (4 float32 per point); the scan is truncated")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def read_calib_file(path: str | Path) -> dict[str, np.ndarray]:
    """Read a KITTI calibration file of ``key: numbers`` lines.

    Handles KITTI raw's ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt`` and
    ``calib_imu_to_velo.txt`` and the odometry benchmark's ``calib.txt``. The ``calib_time`` line
    is text and is skipped; blank lines are ignored.

    Args:
        path: the calibration file.

    Returns:
        key -> 1-D float64 array of the numbers in file order (reshape as needed, e.g. ``R`` to 3x3).

    Raises:
        MissingFileError: no such file (a ``FileNotFoundError`` too).
        DataError: as :func:`read_calib_rows`.

    Example:
        >>> import tempfile, os
        >>> with tempfile.TemporaryDirectory() as d:
        ...     p = os.path.join(d, "calib.txt")
        ...     _ = open(p, "w").write("calib_time: 09-Jan-2012 13:57:47\\nT: 1 2 3\\n")
        ...     read_calib_file(p)["T"]
        array([1., 2., 3.])
    """
    return {key: values for key, (values, _) in read_calib_rows(path).items()}


def _entry(calib: dict[str, np.ndarray], key: str, size: int, path: Path) -> np.ndarray:
    if key not in calib:
        raise DataError(f"{path}: no {key!r} entry (found: {', '.join(sorted(calib)) or 'none'})")
    if calib[key].size != size:
        raise DataError(f"{path}: {key!r} has {calib[key].size} numbers, expected {size}")
    return calib[key]


def velo_to_image(calib_dir: str | Path, camera: int = 2) -> tuple[np.ndarray, tuple[int, int]]:
    """The 3x4 projection from velodyne points to camera ``camera``'s rectified image.

    Args:
        calib_dir: a KITTI raw date folder (e.g. ``.../2011_09_26``) holding
            ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt``.
        camera: 0, 1 (grey) or 2, 3 (colour; 2 is the left one).

    Returns:
        ``P_velo_img`` [3, 4] float64 = P_rect_0k @ R_rect_00 @ T_velo_cam (R_rect_00 padded to
        4x4), and the rectified image shape (H, W) from ``S_rect_0k``.

    Raises:
        MissingFileError: a calibration file is missing (a ``FileNotFoundError`` too).
        DataError: a bad camera index or a missing or malformed entry.
    """
    if camera not in (0, 1, 2, 3):
        raise DataError(f"camera: expected 0, 1, 2 or 3, got {camera!r}")
    calib_dir = Path(calib_dir)
    cam_path = calib_dir / "calib_cam_to_cam.txt"
    velo_path = calib_dir / "calib_velo_to_cam.txt"
    cam2cam = read_calib_file(cam_path)
    velo2cam = read_calib_file(velo_path)

    t_velo_cam = np.eye(4)
    t_velo_cam[:3, :3] = _entry(velo2cam, "R", 9, velo_path).reshape(3, 3)
    t_velo_cam[:3, 3] = _entry(velo2cam, "T", 3, velo_path)
    r_rect = np.eye(4)
    r_rect[:3, :3] = _entry(cam2cam, "R_rect_00", 9, cam_path).reshape(3, 3)
    p_rect = _entry(cam2cam, f"P_rect_0{camera}", 12, cam_path).reshape(3, 4)
    width, height = _entry(cam2cam, f"S_rect_0{camera}", 2, cam_path)
    return p_rect @ r_rect @ t_velo_cam, (int(round(height)), int(round(width)))


def project_velodyne(
    points: np.ndarray,
    p_velo_img: np.ndarray,
    image_shape: tuple[int, int],
    *,
    devkit_offset: bool = True,
) -> np.ndarray:
    """Sparse depth map of velodyne points under a given projection (nearest point per pixel).

    Args:
        points: [N, 3] or [N, 4] velodyne points (a 4th column, reflectance, is ignored).
        p_velo_img: [3, 4] projection from homogeneous velodyne points to homogeneous pixels.
        image_shape: (H, W) of the output.
        devkit_offset: place a point at (round(v) - 1, round(u) - 1) like the devkit-derived
            reference code (True), or at (round(v), round(u)) (False); see the module docstring.

    Returns:
        [H, W] float32 depth in metres, 0 where no point landed.

    Raises:
        ShapeError: ``points`` or ``p_velo_img`` has the wrong shape.
        DataError: non-finite projection or a bad image shape.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ShapeError(f"points: expected shape [N, 3] or [N, 4], got {list(pts.shape)}")
    proj = np.asarray(p_velo_img, dtype=np.float64)
    if proj.shape != (3, 4):
        raise ShapeError(f"p_velo_img: expected shape [3, 4], got {list(proj.shape)}")
    if not np.all(np.isfinite(proj)):
        raise DataError("p_velo_img: contains NaN or inf")
    h, w = (int(s) for s in image_shape)
    if h <= 0 or w <= 0:
        raise DataError(f"image_shape: expected a positive (H, W), got {tuple(image_shape)}")

    xyz = pts[:, :3].astype(np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1) & (xyz[:, 0] >= 0)]
    uvz = xyz @ proj[:, :3].T + proj[:, 3]
    uvz = uvz[uvz[:, 2] > 0]
    z = uvz[:, 2]
    shift = 1 if devkit_offset else 0
    col = np.round(uvz[:, 0] / z) - shift
    row = np.round(uvz[:, 1] / z) - shift
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    flat = (row[inside] * w + col[inside]).astype(np.int64)
    z = z[inside]

    # sort by pixel, then by depth: the first entry of every pixel is its nearest point
    order = np.lexsort((z, flat))
    pixels, first = np.unique(flat[order], return_index=True)
    depth = np.zeros(h * w, dtype=np.float32)
    depth[pixels] = z[order][first]
    return depth.reshape(h, w)


def velodyne_depth_map(
    points: np.ndarray,
    calib_dir: str | Path,
    camera: int = 2,
    *,
    image_shape: tuple[int, int] | None = None,
    devkit_offset: bool = True,
) -> np.ndarray:
    """Depth ground truth of one KITTI raw frame: its velodyne scan seen by camera ``camera``.

    Equivalent to ``project_velodyne(points, *velo_to_image(calib_dir, camera))``; a loader that
    converts many frames of one date should call :func:`velo_to_image` once and reuse it.

    Args:
        points: [N, 3] or [N, 4] scan, e.g. from :func:`read_velodyne_bin`.
        calib_dir: the date folder with ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt``.
        camera: 2 (left colour, Eigen split's ``l``) or 3 (right, ``r``); 0 and 1 for the grey pair.
        image_shape: (H, W) of the output; by default the rectified size ``S_rect_0k``.
        devkit_offset: see :func:`project_velodyne`.

    Returns:
        [H, W] float32 depth (camera z) in metres, 0 where no lidar point projects.
    """
    p_velo_img, shape = velo_to_image(calib_dir, camera)
    return project_velodyne(
        points, p_velo_img, shape if image_shape is None else image_shape, devkit_offset=devkit_offset
    )
