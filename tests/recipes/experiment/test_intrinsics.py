"""Intrinsics from --K, --calib (KITTI calib.txt, OpenCV FileStorage) and --fov-deg; bad values name the flag."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.errors import ArgumentError
from recipes.experiment.intrinsics import parse_K, read_calib_K, resolve_intrinsics

KITTI_P = {
    0: [718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0],
    2: [707.0912, 0.0, 601.8873, 46.88783, 0.0, 707.0912, 183.1104, 0.1178601, 0.0, 0.0, 1.0, 0.006203223],
}


def kitti_calib(path: Path, rows: dict[int, list[float]] = KITTI_P) -> Path:
    path.write_text("".join(f"P{i}: {' '.join(repr(v) for v in row)}\n" for i, row in rows.items()))
    return path


def K_of(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


finite = st.floats(-1e4, 1e4, allow_nan=False)
positive = st.floats(1e-3, 1e5, allow_nan=False)


@given(positive, positive, finite, finite)
def test_K_round_trips_its_four_numbers(fx, fy, cx, cy):
    np.testing.assert_array_equal(parse_K(f"{fx!r},{fy!r},{cx!r},{cy!r}"), K_of(fx, fy, cx, cy))
    np.testing.assert_array_equal(parse_K(f"{fx!r} {fy!r} {cx!r} {cy!r}"), K_of(fx, fy, cx, cy))


@pytest.mark.parametrize(
    "text, says",
    [
        ("700,700,300", "four numbers"),
        ("700,700,300,200,1", "four numbers"),
        ("a,700,300,200", "four numbers"),
        ("", "four numbers"),
        ("0,700,300,200", "positive"),
        ("700,-1,300,200", "positive"),
        ("nan,700,300,200", "finite"),
        ("700,700,inf,200", "finite"),
    ],
)
def test_bad_K_names_the_flag(text, says):
    with pytest.raises(ArgumentError, match=says) as caught:
        parse_K(text)
    assert str(caught.value).startswith("--K:")


def test_kitti_calib_gives_the_left_block_of_the_camera_row(tmp_path):
    path = kitti_calib(tmp_path / "calib.txt")
    for camera in (0, 2):
        np.testing.assert_array_equal(read_calib_K(path, camera), np.array(KITTI_P[camera]).reshape(3, 4)[:, :3])
    with pytest.raises(ArgumentError, match=r"no 'P3:' row for --camera 3 \(have P0, P2\)"):
        read_calib_K(path, 3)


def test_kitti_raw_rectified_rows_are_read_too(tmp_path):
    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text(f"calib_time: 09-Jan-2012 13:57:47\nP_rect_02: {' '.join(map(str, KITTI_P[2]))}\n")
    np.testing.assert_allclose(read_calib_K(path, 2), np.array(KITTI_P[2]).reshape(3, 4)[:, :3])


def test_a_real_kitti_calib_file(shared_data):
    calib = sorted((shared_data / "kitti_odometry" / "sequences").glob("*/calib.txt"))[0]
    P0 = next(line for line in calib.read_text().splitlines() if line.startswith("P0:"))
    expected = np.array([float(v) for v in P0.split()[1:]]).reshape(3, 4)[:, :3]
    np.testing.assert_array_equal(read_calib_K(calib, 0), expected)


def test_bare_rows_are_read_as_P0_P1_and_so_on(tmp_path):
    rows = [KITTI_P[0], KITTI_P[0], KITTI_P[2], KITTI_P[2]]
    for count in (3, 4):
        path = tmp_path / f"bare{count}.txt"
        path.write_text("".join(" ".join(f"{v:.12e}" for v in row) + "\n" for row in rows[:count]))
        np.testing.assert_allclose(read_calib_K(path, 2), np.array(KITTI_P[2]).reshape(3, 4)[:, :3])
        np.testing.assert_allclose(read_calib_K(path, 0), np.array(KITTI_P[0]).reshape(3, 4)[:, :3])
    two = tmp_path / "two.txt"
    two.write_text(" ".join(map(str, KITTI_P[0])) + "\n" + " ".join(map(str, KITTI_P[0])) + "\n")
    with pytest.raises(ArgumentError, match=r"no 'P2:' row for --camera 2 \(have P0, P1\)"):
        read_calib_K(two, 2)


@pytest.mark.parametrize(
    "text, says",
    [
        ("1 2 3\n", "1 row\\(s\\) without 'key:'.*2 to 4 bare rows of 12 numbers"),
        ("1 " * 12 + "\n" + "1 " * 11 + "\n", r":2: P1 \(bare row 2\): expected 12 numbers, got 11"),
        (("1 " * 12 + "\n") * 5, "5 row"),
        ("1 " * 12 + "\nnan " * 1 + "1 " * 11 + "\n", ":2: P1: NaN or infinite"),
    ],
)
def test_bad_bare_rows_name_the_file_and_line(tmp_path, text, says):
    path = tmp_path / "calib.txt"
    path.write_text(text)
    with pytest.raises(ArgumentError, match=f"^--calib {path}.*{says}"):
        read_calib_K(path, 0)


def test_a_bad_calib_file_is_reported_before_torch_is_imported(tmp_path):
    """The check runs on numpy alone: predict's --calib error comes without torch's seconds of imports."""
    bad = tmp_path / "calib.txt"
    bad.write_text("1 2 3\n")
    script = (
        "import sys\n"
        "from recipes.predict import main\n"
        "try:\n"
        f"    main(['--data', 'video', '--root', {str(tmp_path)!r}, '--calib', {str(bad)!r}, '--out', "
        f"{str(tmp_path / 'out')!r}])\n"
        "except SystemExit as exit:\n"
        "    assert exit.code == 2, exit.code\n"
        "assert 'torch' not in sys.modules, 'torch imported before the --calib check'\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--calib" in done.stderr and "bare rows" in done.stderr
    assert not (tmp_path / "out").exists()


def test_kitti_calib_errors_name_file_and_line(tmp_path):
    short = tmp_path / "short.txt"
    short.write_text("P0: 1 0 0 0\nP2: 700 0 300 0 0 700 200 0\n")
    with pytest.raises(ArgumentError, match=rf"--calib {short}:2: P2: expected 12 numbers"):
        read_calib_K(short, 2)
    bad = kitti_calib(tmp_path / "bad.txt", {2: [0.0, 0, 300, 0, 0, 700, 200, 0, 0, 0, 1, 0]})
    with pytest.raises(ArgumentError, match=rf"--calib {bad}:1 \(P2\): the focal lengths must be positive"):
        read_calib_K(bad, 2)
    text = tmp_path / "words.txt"
    text.write_text("P2: seven hundred\n")
    with pytest.raises(ArgumentError, match=f"^--calib {text}"):
        read_calib_K(text, 2)
    with pytest.raises(ArgumentError, match="is not a file"):
        read_calib_K(tmp_path / "missing.txt", 2)


def file_storage(path: Path, **nodes: np.ndarray) -> Path:
    """``path`` written by ``cv2.FileStorage`` with ``nodes`` (name -> matrix)."""
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name, value in nodes.items():
        storage.write(name, value)
    storage.release()
    return path


@pytest.mark.parametrize("suffix, node", [(".yaml", "camera_matrix"), (".xml", "K"), (".yml", "camera_matrix")])
def test_opencv_filestorage_files(tmp_path, suffix, node):
    K = np.array([[520.9, 0.0, 325.1], [0.0, 521.0, 249.7], [0.0, 0.0, 1.0]])
    path = file_storage(tmp_path / f"camera{suffix}", **{node: K, "distortion_coefficients": np.zeros((1, 5))})
    np.testing.assert_array_equal(read_calib_K(path), K)


def test_a_ros_style_camera_matrix_map(tmp_path):
    path = tmp_path / "ros.yaml"
    path.write_text(
        "%YAML:1.0\n---\nimage_width: 640\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0]\n"
    )
    np.testing.assert_array_equal(read_calib_K(path), K_of(500.0, 501.0, 320.0, 240.0))


def test_opencv_files_without_a_camera_matrix_or_with_a_bad_one(tmp_path):
    other = file_storage(tmp_path / "other.yaml", distortion=np.zeros((1, 5)))
    with pytest.raises(ArgumentError, match="no 'camera_matrix' or 'K' node"):
        read_calib_K(other)
    with pytest.raises(ArgumentError, match=r"expected a 3x3 camera matrix, got shape \[4, 4\]"):
        read_calib_K(file_storage(tmp_path / "wrong.yaml", K=np.eye(4)))
    broken = tmp_path / "broken.yaml"
    broken.write_text("%YAML:1.0\ncamera_matrix: [1, 2\n")
    with pytest.raises(ArgumentError, match=f"^--calib {broken}"):
        read_calib_K(broken)


def test_exactly_one_flag_for_a_video_none_for_a_dataset(tmp_path):
    calib = kitti_calib(tmp_path / "calib.txt")
    np.testing.assert_array_equal(
        resolve_intrinsics("video", K="1,2,3,4", calib=None, fov_deg=None).source_kwargs()["K"], K_of(1, 2, 3, 4)
    )
    assert resolve_intrinsics("video", K=None, calib=None, fov_deg=70.0).source_kwargs() == {"fov_deg": 70.0}
    by_calib = resolve_intrinsics("video", K=None, calib=str(calib), fov_deg=None, camera=0)
    assert by_calib.flag == "--calib"
    np.testing.assert_array_equal(by_calib.K, np.array(KITTI_P[0]).reshape(3, 4)[:, :3])
    with pytest.raises(ArgumentError, match="needs the camera intrinsics"):
        resolve_intrinsics("video", K=None, calib=None, fov_deg=None)
    with pytest.raises(ArgumentError, match="^--fov-deg: give one of --K, --calib and --fov-deg, not --K and --fov"):
        resolve_intrinsics("video", K="1,2,3,4", calib=None, fov_deg=60.0)
    with pytest.raises(ArgumentError, match="^--calib: --data kitti_odometry brings its own calibration"):
        resolve_intrinsics("kitti_odometry", K=None, calib=str(calib), fov_deg=None)
    assert resolve_intrinsics("synthetic", K=None, calib=None, fov_deg=None) is None
    for fov in (0.0, 180.0, math.nan):
        with pytest.raises(ArgumentError, match="^--fov-deg: expected an angle"):
            resolve_intrinsics("video", K=None, calib=None, fov_deg=fov)
