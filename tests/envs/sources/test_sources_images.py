"""Image folders: name order, one size, intrinsics from K or a field of view, errors naming the file."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from envs.sources import ImageFolder
from ltmvo.errors import ArgumentError, DataError

H, W = 24, 40


def write_images(folder: Path, count: int = 5, suffixes: tuple[str, ...] = (".png", ".jpg")) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        image = np.full((H, W, 3), 20 * i, dtype=np.uint8)
        cv2.imwrite(str(folder / f"{i:03d}{suffixes[i % len(suffixes)]}"), image)
    (folder / "notes.txt").write_text("not a frame\n")
    (folder / "sub").mkdir()
    cv2.imwrite(str(folder / "sub" / "999.png"), np.zeros((H, W, 3), np.uint8))
    return folder


def test_frames_in_name_order_with_timestamps_from_fps(tmp_path):
    source = ImageFolder(write_images(tmp_path / "frames"), fov_deg=90.0, fps=5.0)
    assert len(source) == 5 and source.image_size == (H, W) and not source.has_ground_truth
    assert [int(round(source.image(i).mean() / 20)) for i in range(5)] == [0, 1, 2, 3, 4]  # PNG and JPEG alike
    np.testing.assert_allclose(source.timestamps, np.arange(5) / 5.0)
    f = 0.5 * W / math.tan(math.radians(45.0))
    np.testing.assert_allclose(source.K, [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    K = np.array([[30.0, 0, 20], [0, 31.0, 12], [0, 0, 1]])
    np.testing.assert_array_equal(ImageFolder(tmp_path / "frames", K=K).K, K)
    assert source.resized_image(2, (12, 20), cv2.INTER_AREA).shape == (12, 20, 3)


def test_bad_folders_and_arguments(tmp_path):
    with pytest.raises(DataError, match="no such folder"):
        ImageFolder(tmp_path / "missing", fov_deg=60.0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no PNG or JPEG images"):
        ImageFolder(tmp_path / "empty", fov_deg=60.0)
    folder = write_images(tmp_path / "frames", suffixes=(".png",))
    with pytest.raises(ArgumentError, match="exactly one of K"):
        ImageFolder(folder)
    with pytest.raises(ArgumentError, match="fov_deg"):
        ImageFolder(folder, fov_deg=180.0)
    with pytest.raises(ArgumentError, match="fps"):
        ImageFolder(folder, fov_deg=60.0, fps=0)
    cv2.imwrite(str(folder / "003.png"), np.zeros((H + 2, W, 3), np.uint8))
    source = ImageFolder(folder, fov_deg=60.0)
    with pytest.raises(DataError, match=f"{folder / '003.png'}: expected a {H}x{W}"):
        source.image(3)
    with pytest.raises(DataError, match="003.png"):
        source.resized_image(3, (12, 20), cv2.INTER_AREA)
