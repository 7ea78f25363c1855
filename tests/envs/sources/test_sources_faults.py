"""Bad input to the real-data sources: one LtmvoError naming the file and line, or the argument.

Repeated calibration keys and timestamps, binary and non-UTF-8 text files, NaN timestamps, a
corrupt image in the middle of the real clip, and out-of-range constructor arguments.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from envs.sources import KittiOdometry, KittiRaw, Resized, Strided, TumRgbd, VideoFile
from ltmvo.errors import ArgumentError, DataError, LtmvoError
from tests.envs.sources.test_sources_kitti import write_odometry, write_raw
from tests.envs.sources.test_sources_tum import write_tum
from tests.envs.sources.test_sources_video import write_video

IDENTITY_P = "P0: 1 0 0 0 0 1 0 0 0 0 1 0"
LATIN1 = "P0: 7.070912e+02 0 6.018873e+02 0 0 7.070912e+02 1.831104e+02 0 0 0 1 0 # r\xe9f\xe9rence\n"


def _real_clip(shared_data: Path, tmp_path: Path, *, copy_images: bool = False) -> Path:
    """The real clip under ``tmp_path`` with its text files copied (to be edited) and the images
    linked, or copied when a test corrupts one."""
    src = shared_data / "kitti_odometry"
    root = tmp_path / "kitti"
    seq = root / "sequences" / "06"
    seq.mkdir(parents=True)
    for name in ("calib.txt", "times.txt"):
        shutil.copy(src / "sequences/06" / name, seq / name)
    if copy_images:
        shutil.copytree(src / "sequences/06/image_0", seq / "image_0")
    else:
        (seq / "image_0").symlink_to(src / "sequences/06/image_0")
    (root / "poses").mkdir()
    shutil.copy(src / "poses/06.txt", root / "poses/06.txt")
    return root


# -- repeated keys --------------------------------------------------------------------------------


def test_a_second_p0_row_in_the_real_calibration_is_an_error_naming_both_lines(shared_data, tmp_path) -> None:
    root = _real_clip(shared_data, tmp_path)
    calib = root / "sequences/06/calib.txt"
    rows = calib.read_text().splitlines()
    good = KittiOdometry(root, "06", camera=0).K
    calib.write_text("\n".join(rows + [IDENTITY_P]) + "\n")
    with pytest.raises(DataError, match=rf"calib\.txt:{len(rows) + 1}: key 'P0' appears twice, on lines 1 and") as info:
        KittiOdometry(root, "06", camera=0)
    assert str(calib) in str(info.value)
    calib.write_text("\n".join(rows) + "\n")  # without the repeat the real K comes back
    np.testing.assert_array_equal(KittiOdometry(root, "06", camera=0).K, good)
    assert good[0, 0] > 700.0


def test_a_repeated_key_of_the_raw_calibration_is_an_error_naming_both_lines(tmp_path: Path) -> None:
    root, _ = write_raw(tmp_path)
    cam = root / "2011_09_26" / "calib_cam_to_cam.txt"
    rows = cam.read_text().splitlines()
    p_line = next(i for i, row in enumerate(rows, start=1) if row.startswith("P_rect_02:"))
    cam.write_text("\n".join(rows + ["P_rect_02: 1 0 0 0 0 1 0 0 0 0 1 0"]) + "\n")
    message = rf"calib_cam_to_cam\.txt:{len(rows) + 1}: key 'P_rect_02' appears twice, on lines {p_line} and"
    with pytest.raises(DataError, match=message):
        KittiRaw(root, "2011_09_26", 1)
    cam.write_text("\n".join(rows) + "\n")
    velo = root / "2011_09_26" / "calib_velo_to_cam.txt"
    velo.write_text(velo.read_text() + "T: 0 0 0\n")
    with pytest.raises(DataError, match=r"calib_velo_to_cam\.txt:6: key 'T' appears twice, on lines 3 and 6"):
        KittiRaw(root, "2011_09_26", 1)


def test_a_repeated_timestamp_in_times_txt_names_both_lines(tmp_path: Path) -> None:
    root = write_odometry(tmp_path)
    (root / "sequences/00/times.txt").write_text("0.0\n\n0.1\n0.1\n0.3\n")
    with pytest.raises(
        DataError, match=r"times\.txt:4: timestamps must increase, 0\.1 \(line 4\) follows 0\.1 \(line 3\)"
    ):
        KittiOdometry(root, "00", camera=0)


def test_tum_rgb_list_repeats(tmp_path: Path) -> None:
    folder = write_tum(tmp_path)
    rgb = folder / "rgb.txt"
    lines = rgb.read_text().splitlines()  # 3 comment lines, then 8 images
    expected = TumRgbd(folder)
    # the same line twice: dropped, with a warning naming both lines
    rgb.write_text("\n".join(lines[:5] + [lines[4]] + lines[5:]) + "\n")
    with pytest.warns(UserWarning, match=r"rgb\.txt:6: repeats line 5 exactly"):
        again = TumRgbd(folder)
    assert len(again) == len(expected) and [f.name for f in again.files] == [f.name for f in expected.files]
    np.testing.assert_array_equal(again.poses, expected.poses)
    # one timestamp, two images
    other = lines[5].split()[1]
    rgb.write_text("\n".join(lines[:5] + [f"{lines[4].split()[0]} {other}"] + lines[6:]) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:6: timestamp \S+ is also on line 5, with another image"):
        TumRgbd(folder)
    # one image, two timestamps
    rgb.write_text("\n".join(lines[:6] + [f"{lines[6].split()[0]} {lines[4].split()[1]}"] + lines[7:]) + "\n")
    with pytest.raises(DataError, match=r"rgb\.txt:7: image rgb/\S+ is also listed on line 5"):
        TumRgbd(folder)


def test_tum_groundtruth_repeats(tmp_path: Path) -> None:
    folder = write_tum(tmp_path)
    gt = folder / "groundtruth.txt"
    lines = gt.read_text().splitlines()  # 2 comment lines, then poses
    expected = TumRgbd(folder)
    # a stamp with another pose: the contradiction is an error naming both lines
    fields = lines[4].split()
    moved = " ".join([fields[0], str(float(fields[1]) + 1.0)] + fields[2:])
    gt.write_text("\n".join(lines[:5] + [moved] + lines[5:]) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt: lines 5 and 6 have the same timestamp"):
        TumRgbd(folder)
    # exact repeats, next to the line and far from it: dropped with a warning, the poses unchanged
    gt.write_text("\n".join(lines[:5] + [lines[4]] + lines[5:12] + [lines[3]] + lines[12:]) + "\n")
    with pytest.warns(UserWarning, match=r"groundtruth\.txt: dropped 2 line\(s\) with a repeated timestamp"):
        again = TumRgbd(folder)
    np.testing.assert_array_equal(again.poses, expected.poses)
    np.testing.assert_array_equal(again.timestamps, expected.timestamps)
    # a stamp out of order names both lines
    gt.write_text("\n".join(lines[:3] + [lines[4], lines[3]] + lines[5:]) + "\n")
    with pytest.raises(
        DataError, match=r"groundtruth\.txt:5: timestamps must increase, .* \(line 5\) follows .* \(line 4\)"
    ):
        TumRgbd(folder)


# -- binary and non-UTF-8 text files ----------------------------------------------------------------


@pytest.mark.parametrize("name", ["calib.txt", "times.txt"])
@pytest.mark.parametrize("content", ["binary", "latin-1"])
def test_binary_or_non_utf8_kitti_text_files_are_one_error_naming_the_file(tmp_path, name, content) -> None:
    root = write_odometry(tmp_path)
    path = root / "sequences/00" / name
    if content == "binary":
        shutil.copy(root / "sequences/00/image_0/000000.png", path)
        message = rf"{name}:1: not UTF-8 text \(byte 0x89 at column 1\)"
    else:
        path.write_bytes(path.read_bytes() + LATIN1.encode("latin-1"))
        line = len(path.read_text("latin-1").splitlines())
        message = rf"{name}:{line}: not UTF-8 text \(byte 0xe9"
    with pytest.raises(DataError, match=message) as info:
        KittiOdometry(root, "00", camera=0)
    assert str(path) in str(info.value) and isinstance(info.value, LtmvoError)


def test_binary_raw_calibration_and_timestamps(tmp_path: Path) -> None:
    root, _ = write_raw(tmp_path)
    date = root / "2011_09_26"
    stamps = date / "2011_09_26_drive_0001_sync/image_02/timestamps.txt"
    saved = stamps.read_bytes()
    stamps.write_bytes(b"2011-09-26 13:02:25.0\n\x00\x01\x02\n")
    with pytest.raises(DataError, match=r"timestamps\.txt:2: a NUL byte"):
        KittiRaw(root, "2011_09_26", 1)
    stamps.write_bytes(saved)
    shutil.copy(date / "2011_09_26_drive_0001_sync/image_02/data/0000000000.png", date / "calib_velo_to_cam.txt")
    with pytest.raises(DataError, match=r"calib_velo_to_cam\.txt:1: not UTF-8 text"):
        KittiRaw(root, "2011_09_26", 1)


@pytest.mark.parametrize("name", ["rgb.txt", "groundtruth.txt"])
def test_binary_or_non_utf8_tum_files_are_one_error_naming_the_file(tmp_path: Path, name: str) -> None:
    folder = write_tum(tmp_path)
    path = folder / name
    path.write_bytes(path.read_bytes() + "# caf\xe9\n".encode("latin-1"))
    line = len(path.read_bytes().splitlines())
    with pytest.raises(DataError, match=rf"{name}:{line}: not UTF-8 text \(byte 0xe9 at column 6\)"):
        TumRgbd(folder)
    shutil.copy(next((folder / "rgb").iterdir()), path)
    with pytest.raises(DataError, match=rf"{name}:1: not UTF-8 text"):
        TumRgbd(folder)


# -- non-finite timestamps --------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "NaN"])
def test_a_non_finite_time_is_named_by_file_and_line(tmp_path: Path, value: str) -> None:
    root = write_odometry(tmp_path)
    (root / "sequences/00/times.txt").write_text(f"0.0\n0.1\n{value}\n0.3\n")
    with pytest.raises(DataError, match=rf"times\.txt:3: expected a finite time in seconds, got '{value}'"):
        KittiOdometry(root, "00", camera=0)
    folder = write_tum(tmp_path / value)
    rgb = folder / "rgb.txt"
    lines = rgb.read_text().splitlines()
    rgb.write_text("\n".join(lines[:4] + [f"{value} {lines[4].split()[1]}"] + lines[5:]) + "\n")
    with pytest.raises(DataError, match=rf"rgb\.txt:5: expected a finite timestamp, got '{value}'"):
        TumRgbd(folder)


def test_a_non_finite_raw_timestamp_is_named_by_file_and_line(tmp_path: Path) -> None:
    root, _ = write_raw(tmp_path)
    stamps = root / "2011_09_26/2011_09_26_drive_0001_sync/image_02/timestamps.txt"
    lines = stamps.read_text().splitlines()
    stamps.write_text("\n".join(lines[:2] + ["2011-09-26 13:02:nan"] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"timestamps\.txt:3: expected a timestamp like"):
        KittiRaw(root, "2011_09_26", 1)


# -- a corrupt image in the middle of the real clip ---------------------------------------------------


def test_a_corrupt_png_in_the_middle_of_the_real_clip_is_a_data_error_naming_it(shared_data, tmp_path) -> None:
    root = _real_clip(shared_data, tmp_path, copy_images=True)
    bad = root / "sequences/06/image_0/000025.png"
    data = bytearray(bad.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # the IEND chunk stays: only decoding finds the damage
    bad.write_bytes(bytes(data))
    src = KittiOdometry(root, "06", camera=0)
    read = []
    with pytest.raises(DataError, match=r"000025\.png: cannot decode the image") as info:
        for frame in src:
            read.append(frame.index)
    assert read == list(range(25)) and isinstance(info.value, LtmvoError)
    with pytest.raises(DataError, match=r"000025\.png: cannot decode the image"):
        Resized(src, 96, 320).image(25)  # the resizing path reads the file itself
    with pytest.raises(DataError, match=r"000025\.png: cannot decode the image"):
        Strided(src, 5).image(5)
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 100)  # no IEND: a truncated download
    with pytest.raises(DataError, match=r"000025\.png: truncated PNG"):
        src.image(25)


# -- constructor arguments ------------------------------------------------------------------------------


@pytest.mark.parametrize("camera", [7, -1, 4, True, 2.0, "2", None])
def test_kitti_camera_outside_0_to_3_is_an_argument_error_before_any_file_is_read(tmp_path, camera) -> None:
    for make in (
        lambda: KittiOdometry(tmp_path / "nowhere", "00", camera=camera),
        lambda: KittiRaw(tmp_path / "nowhere", "2011_09_26", 1, camera=camera),
    ):
        with pytest.raises(ArgumentError, match=r"camera: expected 0, 1, 2 or 3, got") as info:
            make()
        assert isinstance(info.value, LtmvoError) and isinstance(info.value, ValueError)


@pytest.mark.parametrize("drive", ["abc", -1, 10000, "1.5", True])
def test_kitti_raw_drive_must_be_a_drive_number(tmp_path: Path, drive) -> None:
    root, _ = write_raw(tmp_path)
    with pytest.raises(ArgumentError, match="drive: expected a drive number"):
        KittiRaw(root, "2011_09_26", drive)
    assert len(KittiRaw(root, "2011_09_26", "0001")) == len(KittiRaw(root, "2011_09_26", 1)) == 5


@pytest.mark.parametrize("fov", [-5, 0, 180, 200.0, float("nan"), float("inf"), "90", True])
def test_video_field_of_view_outside_0_180_is_an_argument_error_before_the_file_is_opened(tmp_path, fov) -> None:
    with pytest.raises(ArgumentError, match=r"fov_deg: expected a horizontal field of view in \(0, 180\) degrees"):
        VideoFile(tmp_path / "missing.avi", fov_deg=fov)
    path = write_video(tmp_path / "v.avi")
    with pytest.raises(ArgumentError, match="fov_deg"):
        VideoFile(path, fov_deg=fov)
    assert VideoFile(path, fov_deg=90).K[0, 0] > 0


@pytest.mark.parametrize("stride", [0, -2, 1.5, True, "2"])
def test_a_non_positive_stride_is_an_argument_error(shared_data: Path, stride) -> None:
    src = KittiOdometry(shared_data / "kitti_odometry", "06", camera=0)
    with pytest.raises(ArgumentError, match="stride: expected a positive integer") as info:
        Strided(src, stride)
    assert isinstance(info.value, LtmvoError)
    assert len(Strided(src, 5)) == 11


@pytest.mark.parametrize("max_diff", [0, -0.1, float("nan"), float("inf"), "0.02"])
def test_tum_association_tolerance_must_be_positive(tmp_path: Path, max_diff) -> None:
    with pytest.raises(ArgumentError, match="max_diff: expected a positive number of seconds"):
        TumRgbd(tmp_path / "missing", max_diff=max_diff)


def test_a_frame_decoded_from_a_damaged_video_names_the_file(tmp_path: Path) -> None:
    path = write_video(tmp_path / "v.avi")
    src = VideoFile(path, fov_deg=60)
    path.write_bytes(path.read_bytes()[:200])  # the file was cut after the source scanned it
    with pytest.raises(DataError, match=r"v\.avi") as info:
        src.image(len(src) - 1)
    assert isinstance(info.value, LtmvoError)
