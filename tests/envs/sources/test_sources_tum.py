"""TUM RGB-D: association with the ground truth, quaternion poses, sensor intrinsics, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs.sources import TUM_CAMERAS, TumRgbd
from ltmvo.errors import DataError

T0 = 1305031102.175304
RGB_STAMPS = T0 + np.arange(8) / 30.0


def write_tum(root: Path, name: str = "rgbd_dataset_freiburg1_tiny", with_gt: bool = True) -> Path:
    folder = root / name
    (folder / "rgb").mkdir(parents=True)
    lines = ["# color images", "# file: 'rgbd_dataset_freiburg1_tiny.bag'", "# timestamp filename"]
    rng = np.random.default_rng(0)
    for stamp in RGB_STAMPS:
        image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / "rgb" / f"{stamp:.6f}.png"), image)
        lines.append(f"{stamp:.6f} rgb/{stamp:.6f}.png")
    (folder / "rgb.txt").write_text("\n".join(lines) + "\n")
    if with_gt:
        # 100 Hz ground truth, 4 ms after each 10 ms tick, with a gap around image 5 (no pose within 0.02 s).
        gt_stamps = T0 - 0.05 + 0.004 + np.arange(40) * 0.01
        gap = np.abs(gt_stamps - RGB_STAMPS[5]) < 0.03
        rows = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
        for k, stamp in enumerate(gt_stamps[~gap]):
            quat = Rotation.from_rotvec([0.01 * k, -0.02 * k, 0.005 * k]).as_quat()  # x y z w
            position = f"{0.1 * k:.4f} {-0.05 * k:.4f} {1.0 + 0.01 * k:.4f}"
            rows.append(f"{stamp:.4f} {position} " + " ".join(f"{q:.6f}" for q in quat))
        (folder / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    return folder


def _expected_gt(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.loadtxt(folder / "groundtruth.txt")
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(data[:, 4:8]).as_matrix()
    poses[:, :3, 3] = data[:, 1:4]
    return data[:, 0], poses


def test_frames_are_associated_one_to_one_with_the_nearest_pose(tmp_path: Path) -> None:
    folder = write_tum(tmp_path)
    src = TumRgbd(folder)
    gt_stamps, gt_poses = _expected_gt(folder)
    kept = [i for i in range(8) if i != 5]  # image 5 has no pose within 0.02 s
    assert len(src) == 7 and src.has_ground_truth
    np.testing.assert_allclose(src.timestamps, RGB_STAMPS[kept])
    for frame_stamp, pose in zip(src.timestamps, src.poses):
        nearest = int(np.argmin(np.abs(gt_stamps - frame_stamp)))
        assert abs(gt_stamps[nearest] - frame_stamp) < 0.02
        np.testing.assert_allclose(pose, gt_poses[nearest], atol=1e-6)
    assert src.name == "tum-rgbd_dataset_freiburg1_tiny"


def test_sensor_intrinsics_from_the_name_and_undistortion(tmp_path: Path) -> None:
    folder = write_tum(tmp_path)
    src = TumRgbd(folder)
    (fx, fy, cx, cy), dist = TUM_CAMERAS["fr1"]
    np.testing.assert_allclose(src.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    raw = cv2.cvtColor(cv2.imread(str(src.files[0])), cv2.COLOR_BGR2RGB)
    expected = cv2.undistort(raw, src.K, np.array(dist))
    image = src.image(0)
    assert not np.array_equal(image, raw)
    assert np.mean(np.abs(image.astype(int) - expected.astype(int))) < 1.0
    np.testing.assert_array_equal(TumRgbd(folder, undistort=False).image(0), raw)
    # A given K replaces the sensor's, and then nothing is undistorted.
    K = np.array([[500.0, 0, 31.5], [0, 500.0, 23.5], [0, 0, 1]])
    custom = TumRgbd(folder, K=K)
    np.testing.assert_array_equal(custom.K, K)
    np.testing.assert_array_equal(custom.image(0), raw)


def test_fr3_has_no_distortion_and_unknown_sensors_need_k(tmp_path: Path) -> None:
    fr3 = TumRgbd(write_tum(tmp_path, "rgbd_dataset_freiburg3_tiny"))
    assert fr3.K[0, 0] == 535.4
    raw = cv2.cvtColor(cv2.imread(str(fr3.files[2])), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(fr3.image(2), raw)
    unknown = write_tum(tmp_path, "my_sequence")
    with pytest.raises(DataError, match="cannot tell the sensor"):
        TumRgbd(unknown)
    assert TumRgbd(unknown, K=np.diag([500.0, 500.0, 1.0])).K[0, 0] == 500.0


def test_without_groundtruth_every_image_is_a_frame(tmp_path: Path) -> None:
    src = TumRgbd(write_tum(tmp_path, with_gt=False))
    assert len(src) == 8 and not src.has_ground_truth and src[3].pose is None


def test_bad_input_names_file_and_line(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="TUM RGB-D sequence folder not found"):
        TumRgbd(tmp_path / "missing")
    folder = write_tum(tmp_path)
    rgb = folder / "rgb.txt"
    lines = rgb.read_text().splitlines()
    rgb.write_text("\n".join(lines[:4] + [lines[5], lines[4]] + lines[6:]) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:6: timestamps must increase, \S+ \(line 6\) follows \S+ \(line 5\)"):
        TumRgbd(folder)
    rgb.write_text("\n".join(lines[:4] + ["1305031102.2 rgb/missing.png"] + lines[5:]) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:5: image .*missing\.png not found"):
        TumRgbd(folder)
    rgb.write_text("\n".join(lines[:4] + ["1305031102.2"] + lines[5:]) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:5: expected 'timestamp filename'"):
        TumRgbd(folder)
    rgb.write_text("\n".join(lines) + "\n")
    gt = folder / "groundtruth.txt"
    gt_lines = gt.read_text().splitlines()
    gt.write_text("\n".join(gt_lines[:3] + ["1305031102.1 0 0 0 0 0 0"] + gt_lines[4:]) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt:4: expected 8 numbers"):
        TumRgbd(folder)
    gt.write_text("\n".join(gt_lines[:3] + [gt_lines[4], gt_lines[3]] + gt_lines[5:]) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt:5: timestamps must increase"):
        TumRgbd(folder)
