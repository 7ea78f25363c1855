"""Velodyne -> camera depth ground truth on tiny synthetic scans with a known calibration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ltmvo.errors import DataError, ShapeError
from ltmvo.evaluation.velodyne import (
    project_velodyne,
    read_calib_file,
    read_velodyne_bin,
    velo_to_image,
    velodyne_depth_map,
)

# Velodyne axes (x forward, y left, z up) -> camera axes (x right, y down, z forward), with the
# camera 0.5 m ahead of the lidar: X_cam = R X_velo + T, so z_cam = x_velo - 0.5.
R_VELO_CAM = "0 -1 0 0 0 -1 1 0 0"
T_VELO_CAM = "0 0 -0.5"
# f = 4 px, principal point (4, 3), a 10 x 8 image; camera 3 sits 1 m to the right (f b = 4).
P_RECT_02 = "4 0 4 0 0 4 3 0 0 0 1 0"
P_RECT_03 = "4 0 4 -4 0 4 3 0 0 0 1 0"


def write_calib(folder: Path, r_rect: str = "1 0 0 0 1 0 0 0 1") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        "corner_dist: 9.950000e-02\n"
        f"R_rect_00: {r_rect}\n"
        "S_rect_02: 1.000000e+01 8.000000e+00\n"
        f"P_rect_02: {P_RECT_02}\n"
        "S_rect_03: 1.000000e+01 8.000000e+00\n"
        f"P_rect_03: {P_RECT_03}\n"
    )
    (folder / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {R_VELO_CAM}\nT: {T_VELO_CAM}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"
    )
    return folder


# Each point with where it lands in camera 2 by hand (u = 4 x_c / z + 4, v = 4 y_c / z + 3):
POINTS = np.array(
    [
        [10.5, 0.0, 0.0, 0.3],  # z 10, (u, v) = (4, 3): hidden behind the next point
        [5.5, 0.0, 0.0, 0.9],  # z 5, (4, 3): nearest at that pixel
        [4.5, -2.0, 1.0, 0.5],  # cam (2, -1, 4): (6, 2)
        [20.5, 0.0, 0.0, 0.1],  # z 20, (4, 3) again, after the nearest one
        [-5.0, 0.0, 0.0, 0.2],  # behind the lidar
        [0.2, 0.0, 0.0, 0.2],  # in front of the lidar, 0.3 m behind the camera
        [1.5, -10.0, 0.0, 0.2],  # cam (10, 0, 1): u = 44, outside the image
    ],
    dtype=np.float32,
)


def test_projection_places_points_and_keeps_the_nearest(tmp_path: Path) -> None:
    calib = write_calib(tmp_path / "2011_09_26")
    depth = velodyne_depth_map(POINTS, calib, camera=2)
    assert depth.shape == (8, 10) and depth.dtype == np.float32
    # the devkit convention: column round(u) - 1, row round(v) - 1
    expected = np.zeros((8, 10), dtype=np.float32)
    expected[2, 3] = 5.0
    expected[1, 5] = 4.0
    np.testing.assert_allclose(depth, expected, atol=1e-6)

    plain = velodyne_depth_map(POINTS, calib, camera=2, devkit_offset=False)
    assert np.count_nonzero(plain) == 2
    assert plain[3, 4] == pytest.approx(5.0) and plain[2, 6] == pytest.approx(4.0)

    # the nearest point wins whatever the order of the scan
    rng = np.random.default_rng(0)
    for _ in range(3):
        np.testing.assert_array_equal(velodyne_depth_map(POINTS[rng.permutation(len(POINTS))], calib), depth)


def test_right_camera_uses_its_own_projection(tmp_path: Path) -> None:
    calib = write_calib(tmp_path / "2011_09_26")
    depth = velodyne_depth_map(POINTS[:3, :3], calib, camera=3, devkit_offset=False)
    # u shifts by -f b / z: the z = 5 and z = 10 points, one pixel in camera 2, separate by parallax
    # (4 - 4/5 = 3.2 -> 3, 4 - 4/10 = 3.6 -> 4); the z = 4 point moves to 6 - 4/4 = 5
    expected = np.zeros((8, 10), dtype=np.float32)
    expected[3, 3], expected[3, 4], expected[2, 5] = 5.0, 10.0, 4.0
    np.testing.assert_allclose(depth, expected, atol=1e-6)


def test_rectifying_rotation_is_applied_between_lidar_and_projection(tmp_path: Path) -> None:
    # R_rect_00 turns the camera 90 deg about its optical axis: (x, y, z) -> (-y, x, z)
    calib = write_calib(tmp_path / "d", r_rect="0 -1 0 1 0 0 0 0 1")
    depth = velodyne_depth_map(POINTS[2:3], calib, devkit_offset=False)
    # cam (2, -1, 4) -> rect (1, 2, 4) -> (u, v) = (5, 5)
    assert np.argwhere(depth).tolist() == [[5, 5]]
    p, shape = velo_to_image(calib, 2)
    assert shape == (8, 10) and p.shape == (3, 4)


def test_image_shape_override_crops_the_map(tmp_path: Path) -> None:
    calib = write_calib(tmp_path / "d")
    depth = velodyne_depth_map(POINTS, calib, image_shape=(3, 5))
    assert depth.shape == (3, 5)
    # the z = 4 point at column 5 now falls outside; the z = 5 point at (2, 3) stays
    assert np.argwhere(depth).tolist() == [[2, 3]]


@given(
    xyz=arrays(np.float64, (40, 3), elements=st.floats(-3.0, 3.0)),
    forward=arrays(np.float64, (40,), elements=st.floats(-1.0, 12.0)),
)
def test_every_pixel_holds_the_nearest_point_landing_on_it(xyz: np.ndarray, forward: np.ndarray) -> None:
    pts = xyz.copy()
    pts[:, 0] = forward  # mostly ahead; some behind the lidar, some between lidar and camera
    # depth d = x - 0.5, u = 3 - 2 y / d, v = 2 - 2 z / d on a 4 x 6 image: many points share pixels
    p = np.array([[3.0, -2.0, 0, -1.5], [2.0, 0, -2.0, -1.0], [1.0, 0, 0, -0.5]])
    depth = project_velodyne(pts, p, (4, 6), devkit_offset=False)
    nearest: dict[tuple[int, int], float] = {}
    # same float arithmetic as the implementation, so rounding ties cannot differ
    homogeneous = pts @ p[:, :3].T + p[:, 3]
    for x, h in zip(pts, homogeneous):
        if x[0] < 0 or h[2] <= 0:
            continue
        r, c = int(np.round(h[1] / h[2])), int(np.round(h[0] / h[2]))
        if 0 <= r < 4 and 0 <= c < 6:
            nearest[(r, c)] = min(nearest.get((r, c), np.inf), h[2])
    expected = np.zeros((4, 6), dtype=np.float32)
    for (r, c), z in nearest.items():
        expected[r, c] = z
    np.testing.assert_allclose(depth, expected, rtol=1e-6)


def test_read_velodyne_bin_round_trip_and_truncation(tmp_path: Path) -> None:
    path = tmp_path / "0000000000.bin"
    POINTS.astype("<f4").tofile(path)
    scan = read_velodyne_bin(path)
    assert scan.dtype == np.float32 and scan.shape == (7, 4)
    np.testing.assert_array_equal(scan, POINTS)

    truncated = tmp_path / "0000000001.bin"
    truncated.write_bytes(path.read_bytes()[:-6])
    with pytest.raises(DataError, match=r"0000000001\.bin.*106 bytes.*multiple of 16"):
        read_velodyne_bin(truncated)


def test_read_calib_file_parses_numbers_and_skips_calib_time(tmp_path: Path) -> None:
    calib = write_calib(tmp_path / "d")
    cam = read_calib_file(calib / "calib_cam_to_cam.txt")
    assert "calib_time" not in cam
    assert cam["corner_dist"].tolist() == [0.0995]
    assert cam["P_rect_03"].reshape(3, 4)[0, 3] == -4.0
    assert read_calib_file(calib / "calib_velo_to_cam.txt")["T"].tolist() == [0.0, 0.0, -0.5]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("R: 1 0 0\nP_rect_02 1 2 3\n", r"bad\.txt:2: expected 'key: numbers'"),
        ("calib_time: x\n\nK_00: 1 2 oops\n", r"bad\.txt:3: K_00: not a list of numbers: '1 2 oops'"),
        ("T: 1 2 3\nT: 4 5 6\n", r"bad\.txt:2: key 'T' appears twice, on lines 1 and 2"),
        ("T: 1 2 3\nR: 1\n\nT: 1 2 3\n", r"bad\.txt:4: key 'T' appears twice, on lines 1 and 4"),
        ("calib_time: a\ncalib_time: b\n", r"bad\.txt:2: key 'calib_time' appears twice, on lines 1 and 2"),
        ("T: 1 nan 3\n", r"bad\.txt:1: T: NaN or infinite value"),
        ("T: 1 2 inf\n", r"bad\.txt:1: T: NaN or infinite value"),
        ("T:\n", r"bad\.txt:1: key 'T' has no numbers"),
    ],
)
def test_read_calib_file_names_file_and_line_on_malformed_input(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(DataError, match=message):
        read_calib_file(path)


def test_missing_or_malformed_calibration_entries_are_named(tmp_path: Path) -> None:
    calib = write_calib(tmp_path / "d")
    with pytest.raises(DataError, match=r"calib_cam_to_cam\.txt: no 'P_rect_01'"):
        velo_to_image(calib, camera=1)
    (calib / "calib_velo_to_cam.txt").write_text(f"R: {R_VELO_CAM}\nT: 0 0\n")
    with pytest.raises(DataError, match=r"calib_velo_to_cam\.txt: 'T' has 2 numbers, expected 3"):
        velo_to_image(calib)
    with pytest.raises(DataError, match="camera"):
        velo_to_image(calib, camera=4)
    with pytest.raises(FileNotFoundError):
        velo_to_image(tmp_path / "nowhere")


def test_point_array_shapes_are_checked() -> None:
    p = np.zeros((3, 4))
    with pytest.raises(ShapeError, match="points"):
        project_velodyne(np.zeros((5, 2)), p, (4, 4))
    with pytest.raises(ShapeError, match="p_velo_img"):
        project_velodyne(np.zeros((5, 4)), np.zeros((4, 4)), (4, 4))
