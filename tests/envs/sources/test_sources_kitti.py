"""KITTI odometry (the real clip and tiny folders written here) and KITTI raw with OXTS poses."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs.sources import KittiOdometry, KittiRaw, Resized
from ltmvo.errors import DataError

P0 = np.array([[700.0, 0.0, 15.0, 0.0], [0.0, 700.0, 10.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
P2 = np.array([[700.0, 0.0, 14.0, 44.0], [0.0, 700.0, 9.5, 0.2], [0.0, 0.0, 1.0, 0.003]])


def _row(values: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.ravel(values))


def _poses(n: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(np.outer(np.arange(n), [0.0, 0.02, 0.0])).as_matrix()
    poses[:, 2, 3] = np.arange(n) * 1.1
    poses[:, 0, 3] = np.arange(n) * 0.1
    return poses


def write_odometry(root: Path, n: int = 4, seq: str = "00") -> Path:
    """A tiny odometry folder: grey camera 0, colour camera 2, P0..P3 and Tr, times, poses."""
    seq_dir = root / "sequences" / seq
    for cam in (0, 2):
        folder = seq_dir / f"image_{cam}"
        folder.mkdir(parents=True)
        for i in range(n):
            img = np.full((20, 30) if cam == 0 else (20, 30, 3), 10 * i + cam, dtype=np.uint8)
            img[..., 5:9] = 200
            cv2.imwrite(str(folder / f"{i:06d}.png"), img)
    P1 = P0.copy()
    P1[0, 3] = -0.54 * 700
    rows = [f"P0: {_row(P0)}", f"P1: {_row(P1)}", f"P2: {_row(P2)}", f"P3: {_row(P2)}", f"Tr: {_row(np.eye(4)[:3])}"]
    (seq_dir / "calib.txt").write_text("\n".join(rows) + "\n")
    (seq_dir / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    (root / "poses").mkdir()
    (root / "poses" / f"{seq}.txt").write_text("".join(_row(p[:3]) + "\n" for p in _poses(n)))
    return root


# -- the real clip -------------------------------------------------------------------------------


def test_real_clip_sequence_06_camera_0(shared_data: Path) -> None:
    root = shared_data / "kitti_odometry"
    src = KittiOdometry(root, "06", camera=0)
    assert len(src) == 51 and src.has_ground_truth and src.name == "kitti-odometry-06-cam0"
    np.testing.assert_allclose(src.K, [[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])
    np.testing.assert_allclose(src.timestamps, np.loadtxt(root / "sequences/06/times.txt"))
    expected = np.loadtxt(root / "poses/06.txt").reshape(-1, 3, 4)
    np.testing.assert_allclose(src.poses[:, :3], expected)
    frame = src[7]
    raw = cv2.imread(str(root / "sequences/06/image_0/000007.png"), cv2.IMREAD_UNCHANGED)
    assert frame.image.shape == (370, 1226, 3) and frame.index == 7
    for c in range(3):  # grey replicated to 3 channels
        np.testing.assert_array_equal(frame.image[..., c], raw)
    length = np.linalg.norm(np.diff(src.poses[:, :3, 3], axis=0), axis=1).sum()
    assert 55.0 < length < 65.0


def test_real_clip_resized_scales_k_with_the_pixel_area_convention(shared_data: Path) -> None:
    src = KittiOdometry(shared_data / "kitti_odometry", 6, camera=0)
    small = Resized(src, 128, 416)
    sx, sy = 416 / 1226, 128 / 370
    K = small.K
    np.testing.assert_allclose(K[0, 0], 707.0912 * sx)
    np.testing.assert_allclose(K[1, 1], 707.0912 * sy)
    np.testing.assert_allclose(K[0, 2], (601.8873 + 0.5) * sx - 0.5)
    np.testing.assert_allclose(K[1, 2], (183.1104 + 0.5) * sy - 0.5)
    image = small.image(3)
    np.testing.assert_array_equal(image, cv2.resize(src.image(3), (416, 128), interpolation=cv2.INTER_AREA))
    np.testing.assert_array_equal(small.poses, src.poses)


# -- tiny folders: the colour camera and the calibration ----------------------------------------


def test_colour_camera_uses_its_p_row_and_its_own_centre(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    cam0 = KittiOdometry(root, "00", camera=0)
    cam2 = KittiOdometry(root, "00", camera=2)
    np.testing.assert_allclose(cam2.K, P2[:, :3])
    t2 = np.linalg.solve(P2[:, :3], P2[:, 3])  # camera 2 sits at -t2 in camera-0 coordinates
    for P_0, P_2 in zip(cam0.poses, cam2.poses):
        np.testing.assert_allclose(P_2[:3, :3], P_0[:3, :3])
        np.testing.assert_allclose(P_2[:3, 3], P_0[:3, 3] - P_0[:3, :3] @ t2, atol=1e-12)
    assert cam2.image(1).shape == (20, 30, 3)
    np.testing.assert_array_equal(cam0.image(2)[..., 0], cam0.image(2)[..., 2])


# -- bad input ------------------------------------------------------------------------------------


def test_missing_root_sequence_or_image_folder(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="KITTI odometry root not found"):
        KittiOdometry(tmp_path / "nowhere", "00")
    root = write_odometry(tmp_path / "kitti")
    with pytest.raises(DataError, match=r"sequences/05: sequence 05 not found"):
        KittiOdometry(root, 5)
    with pytest.raises(DataError, match="image folder of camera 1 not found"):
        KittiOdometry(root, "00", camera=1)
    with pytest.raises(ValueError, match="camera"):
        KittiOdometry(root, "00", camera=4)


def test_empty_image_folder(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    for f in (root / "sequences/00/image_0").iterdir():
        f.unlink()
    with pytest.raises(DataError, match=r"image_0: no PNG images"):
        KittiOdometry(root, "00", camera=0)


def test_corrupt_and_truncated_pngs_fail_when_read_naming_the_file(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    folder = root / "sequences/00/image_0"
    data = (folder / "000002.png").read_bytes()
    (folder / "000002.png").write_bytes(data[: len(data) // 2])
    corrupt = bytearray((folder / "000003.png").read_bytes())
    corrupt[40:60] = b"\x00" * 20
    (folder / "000003.png").write_bytes(bytes(corrupt))
    src = KittiOdometry(root, "00", camera=0)  # metadata only: opens fine
    assert src.image(1).shape == (20, 30, 3)
    with pytest.raises(DataError, match=r"000002\.png: truncated PNG"):
        src.image(2)
    with pytest.raises(DataError, match=r"000003\.png: cannot decode"):
        src[3]


def test_malformed_calibration_line_names_file_and_line(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    calib = root / "sequences/00/calib.txt"
    lines = calib.read_text().splitlines()
    lines[2] = "P2: 1.0 2.0 three"
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"calib\.txt:3: P2: not a list of numbers"):
        KittiOdometry(root, "00", camera=0)
    lines[2] = "P2: 1.0 2.0 3.0"
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"calib\.txt:3: P2: expected 12 numbers, got 3"):
        KittiOdometry(root, "00", camera=2)
    calib.write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(DataError, match=r"calib\.txt: no 'P2:' row"):
        KittiOdometry(root, "00", camera=2)
    calib.write_text("P0 1 2 3\n")
    with pytest.raises(DataError, match=r"calib\.txt:1: expected 'key: numbers'"):
        KittiOdometry(root, "00", camera=0)


def test_bare_calibration_rows_where_the_labels_are_missing(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    labelled = KittiOdometry(root, "00", camera=2)
    calib = root / "sequences/00/calib.txt"
    P1 = P0.copy()
    P1[0, 3] = -0.54 * 700
    calib.write_text("".join(_row(P) + "\n" for P in (P0, P1, P2, P2)))
    bare = KittiOdometry(root, "00", camera=2)
    np.testing.assert_array_equal(bare.K, labelled.K)
    np.testing.assert_array_equal(bare.poses, labelled.poses)
    calib.write_text(_row(P0) + "\n" + _row(P1) + "\n")
    with pytest.raises(DataError, match=r"calib\.txt: no 'P2:' row \(have P0, P1\)"):
        KittiOdometry(root, "00", camera=2)


def test_pose_file_errors(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    pose_file = root / "poses/00.txt"
    lines = pose_file.read_text().splitlines()
    pose_file.write_text("\n".join(lines[:3]) + "\n")
    with pytest.raises(DataError, match=r"00\.txt: fewer poses \(3\) than frames"):
        KittiOdometry(root, "00", camera=0)
    pose_file.write_text("\n".join(lines[:2] + ["1 0 0 0 0 1 0 0 0 0 1"] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"00\.txt:3: expected 12 numbers"):
        KittiOdometry(root, "00", camera=0)
    pose_file.unlink()  # no pose file: a test sequence, without ground truth
    assert not KittiOdometry(root, "00", camera=0).has_ground_truth


def test_timestamp_errors(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    times = root / "sequences/00/times.txt"
    times.write_text("0.0\n0.1\n0.1\n0.3\n")
    with pytest.raises(DataError, match=r"times\.txt:3: timestamps must increase"):
        KittiOdometry(root, "00", camera=0)
    times.write_text("0.0\n0.1\n")
    with pytest.raises(DataError, match=r"times\.txt: 2 timestamps, but the images go up to frame 3"):
        KittiOdometry(root, "00", camera=0)
    times.write_text("0.0\n0.1\nabc\n0.3\n")
    with pytest.raises(DataError, match=r"times\.txt:3: expected one number"):
        KittiOdometry(root, "00", camera=0)


# -- KITTI raw ------------------------------------------------------------------------------------

EARTH = 6378137.0
R_VELO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # x fwd, y left, z up -> camera


def _raw_calibration() -> dict[str, np.ndarray]:
    imu_velo = np.eye(4)
    imu_velo[:3, :3] = Rotation.from_euler("z", 0.01).as_matrix()
    imu_velo[:3, 3] = [-0.81, 0.32, -0.80]
    velo_cam = np.eye(4)
    velo_cam[:3, :3] = Rotation.from_euler("x", 0.005).as_matrix() @ R_VELO_CAM
    velo_cam[:3, 3] = [-0.004, -0.076, -0.27]
    rect = np.eye(4)
    rect[:3, :3] = Rotation.from_euler("y", 0.003).as_matrix()
    return {"imu_velo": imu_velo, "velo_cam": velo_cam, "rect": rect}


def write_raw(root: Path, n: int = 5, with_oxts: bool = True) -> tuple[Path, np.ndarray]:
    """A tiny KITTI raw drive whose vehicle (IMU) follows a known metric path; returns the IMU poses."""
    date_dir = root / "2011_09_26"
    drive = date_dir / "2011_09_26_drive_0001_sync"
    data = drive / "image_02" / "data"
    data.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(data / f"{i:010d}.png"), np.full((20, 30, 3), 30 * i, dtype=np.uint8))
    stamps = [f"2011-09-26 13:02:{25 + 0.103 * i:012.9f}" for i in range(n)]
    (drive / "image_02" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    cal = _raw_calibration()
    P_rect_02 = np.array([[700.0, 0.0, 15.0, 44.0], [0.0, 700.0, 10.0, 0.2], [0.0, 0.0, 1.0, 0.003]])
    (date_dir / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
        f"S_rect_02: 3.000000e+01 2.000000e+01\nR_rect_00: {_row(cal['rect'][:3, :3])}\n"
        f"P_rect_00: {_row(P0)}\nP_rect_02: {_row(P_rect_02)}\n"
    )
    (date_dir / "calib_imu_to_velo.txt").write_text(
        f"calib_time: 25-May-2012 16:47:16\nR: {_row(cal['imu_velo'][:3, :3])}\nT: {_row(cal['imu_velo'][:3, 3])}\n"
    )
    (date_dir / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {_row(cal['velo_cam'][:3, :3])}\nT: {_row(cal['velo_cam'][:3, 3])}\n"
        "delta_f: 0.0 0.0\ndelta_c: 0.0 0.0\n"
    )
    # The vehicle drives north-east along a gentle curve, climbing, with some roll and pitch.
    k = np.arange(n, dtype=np.float64)
    east, north, alt = 7.0 * k, 3.0 * k + 0.2 * k**2, 110.0 + 0.05 * k
    roll, pitch, yaw = 0.01 * np.sin(k), 0.02 * np.cos(k), 0.4 + 0.05 * k
    imu = np.tile(np.eye(4), (n, 1, 1))
    imu[:, :3, :3] = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], -1)).as_matrix()
    imu[:, :3, 3] = np.stack([east, north, alt], -1)
    if with_oxts:
        lat0 = 49.0
        scale = np.cos(np.radians(lat0))
        y0 = scale * EARTH * np.log(np.tan(np.radians(90.0 + lat0) / 2.0))
        lat = np.degrees(2.0 * np.arctan(np.exp((y0 + north) / (scale * EARTH)))) - 90.0
        lon = np.degrees(east / (scale * EARTH))
        (drive / "oxts" / "data").mkdir(parents=True)
        for i in range(n):
            packet = [lat[i], lon[i], alt[i], roll[i], pitch[i], yaw[i]] + [0.0] * 24
            (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(" ".join(f"{v:.15f}" for v in packet) + "\n")
    return root, imu


def test_raw_poses_follow_oxts_through_the_calibration_chain(tmp_path: Path) -> None:
    root, imu = write_raw(tmp_path)
    src = KittiRaw(root, "2011_09_26", 1, camera=2)
    assert len(src) == 5 and src.has_ground_truth and src.image_size == (20, 30)
    cal = _raw_calibration()
    to_rect2 = np.eye(4)
    to_rect2[:3, 3] = np.linalg.solve(P0[:, :3], [44.0, 0.2, 0.003])
    imu_to_cam = to_rect2 @ cal["rect"] @ cal["velo_cam"] @ cal["imu_velo"]
    world_cam = imu @ np.linalg.inv(imu_to_cam)
    expected = np.linalg.inv(world_cam[0]) @ world_cam
    np.testing.assert_allclose(src.poses, expected, atol=1e-6)
    np.testing.assert_allclose(src.poses[0], np.eye(4), atol=1e-12)
    # The camera looks where the vehicle drives: frame 2's camera is ahead along frame 1's optical axis.
    step = np.linalg.inv(src.poses[1]) @ src.poses[2]
    assert step[2, 3] > 5.0 and abs(step[0, 3]) < 1.0 and abs(step[1, 3]) < 1.0
    np.testing.assert_allclose(src.timestamps, 0.103 * np.arange(5), atol=1e-9)
    np.testing.assert_allclose(src.K, [[700, 0, 15], [0, 700, 10], [0, 0, 1]])


def test_raw_without_oxts_has_no_ground_truth(tmp_path: Path) -> None:
    root, _ = write_raw(tmp_path, with_oxts=False)
    src = KittiRaw(root, "2011_09_26", "0001")
    assert not src.has_ground_truth and src.poses is None
    assert src[4].image[0, 0, 0] == 120


def test_raw_bad_input(tmp_path: Path) -> None:
    root, _ = write_raw(tmp_path)
    drive = root / "2011_09_26" / "2011_09_26_drive_0001_sync"
    with pytest.raises(DataError, match="drive folder 2011_09_26_drive_0002_sync not found"):
        KittiRaw(root, "2011_09_26", 2)
    with pytest.raises(DataError, match="date folder 2011_10_03 not found"):
        KittiRaw(root, "2011_10_03", 1)
    (drive / "oxts" / "data" / "0000000003.txt").unlink()
    with pytest.raises(DataError, match=r"0000000003\.txt: fewer poses than frames"):
        KittiRaw(root, "2011_09_26", 1)
    (drive / "oxts" / "data" / "0000000003.txt").write_text("49.0 8.0 abc\n")
    with pytest.raises(DataError, match=r"0000000003\.txt:1: not a list of numbers"):
        KittiRaw(root, "2011_09_26", 1)
    stamps = drive / "image_02" / "timestamps.txt"
    lines = stamps.read_text().splitlines()
    stamps.write_text("\n".join([lines[0], lines[2], lines[1]] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"timestamps\.txt:3: timestamps must increase"):
        KittiRaw(root, "2011_09_26", 1)
    stamps.write_text("\n".join(lines[:1] + ["13:02:25.1"] + lines[2:]) + "\n")
    with pytest.raises(DataError, match=r"timestamps\.txt:2: expected a timestamp"):
        KittiRaw(root, "2011_09_26", 1)


def test_raw_depth_comes_from_the_velodyne_scans(tmp_path: Path) -> None:
    root, _ = write_raw(tmp_path, n=2)
    src = KittiRaw(root, "2011_09_26", 1, camera=2)
    assert not src.has_depth  # no scans yet
    velo = root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "velodyne_points" / "data"
    velo.mkdir(parents=True)
    cal = _raw_calibration()
    # points 10 m and 20 m in front of the rectified camera, expressed in velodyne coordinates
    in_cam = np.array([[0.0, 0.0, 10.0, 1.0], [0.1, 0.05, 20.0, 1.0]])
    in_velo = (np.linalg.inv(cal["rect"] @ cal["velo_cam"]) @ in_cam.T).T
    scan = np.concatenate([in_velo[:, :3], np.ones((2, 1))], 1).astype(np.float32)
    for i in range(2):
        scan.tofile(velo / f"{i:010d}.bin")
    src = KittiRaw(root, "2011_09_26", 1, camera=2)
    assert src.has_depth
    depth = src.depth(1)
    assert depth.shape == src.image_size
    assert sorted(np.round(depth[depth > 0], 2).tolist()) == pytest.approx([10.0 + 0.003, 20.0 + 0.003], abs=0.02)
    (velo / "0000000001.bin").write_bytes(b"\x00" * 10)  # truncated scan: named in the error
    with pytest.raises(DataError, match="0000000001.bin"):
        src.depth(1)


def test_resizing_before_the_rgb_conversion_gives_the_same_pixels(shared_data: Path, tmp_path: Path) -> None:
    raw = KittiOdometry(shared_data / "kitti_odometry", "06", camera=0)
    small = Resized(raw, 64, 128)
    for i in (0, 25, 50):  # grey camera: resized in one channel, then replicated
        expected = cv2.resize(raw.image(i), (128, 64), interpolation=cv2.INTER_AREA)
        assert np.array_equal(small.image(i), expected)
    root, _ = write_raw(tmp_path, n=2)  # a colour camera: resized in BGR, then converted
    colour = KittiRaw(root, "2011_09_26", 1, camera=2)
    frame = (np.arange(20 * 30 * 3) % 251).astype(np.uint8).reshape(20, 30, 3)
    cv2.imwrite(str(colour.files[1]), frame)
    assert np.array_equal(
        Resized(colour, 10, 15).image(1), cv2.resize(frame[..., ::-1], (15, 10), interpolation=cv2.INTER_AREA)
    )
    cv2.imwrite(str(colour.files[0]), frame[:10])  # a frame of another size is an error naming it
    with pytest.raises(DataError, match=r"0000000000\.png: expected a 20x30 image"):
        Resized(colour, 10, 15).image(0)
