"""Frames, indexing, Resized / Strided, and reading images with clear errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from envs.sources import Frame, Resized, Source, Strided, SyntheticSource, kitti_like_intrinsics, read_image
from ltmvo.errors import DataError, ShapeError


class Constant(Source):
    """A source of flat frames whose grey level is the frame index."""

    def __init__(self, n: int = 6, poses: bool = True, stamps: np.ndarray | None = None) -> None:
        gt = np.tile(np.eye(4), (n, 1, 1))
        gt[:, 2, 3] = np.arange(n)
        super().__init__(
            name="constant",
            K=np.diag([50.0, 50.0, 1.0]),
            timestamps=np.arange(n) * 0.1 if stamps is None else stamps,
            poses=gt if poses else None,
            image_size=(8, 10),
        )

    def _read_image(self, index: int) -> np.ndarray:
        return np.full((8, 10, 3), index, dtype=np.uint8)


def test_frames_are_independent_copies() -> None:
    src = Constant()
    frame = src[2]
    assert isinstance(frame, Frame) and frame.index == 2 and frame.timestamp == pytest.approx(0.2)
    assert frame.K.dtype == np.float64 and frame.pose[2, 3] == 2.0 and frame.image[0, 0, 0] == 2
    frame.K[0, 0] = -1.0
    frame.pose[2, 3] = 99.0
    src.poses[0, 2, 3] = 99.0
    assert src.K[0, 0] == 50.0 and src[2].pose[2, 3] == 2.0 and src.poses[0, 2, 3] == 0.0
    assert Constant(poses=False)[1].pose is None


def test_indexing_negative_out_of_range_and_slices() -> None:
    src = Constant(6)
    assert src[-1].index == 5 and len(list(src)) == 6
    with pytest.raises(IndexError, match="frame index 6 out of range for 6 frames"):
        src[6]
    with pytest.raises(TypeError, match="integer"):
        src[1.5]
    part = src[1:6:2]
    assert isinstance(part, Strided) and len(part) == 3
    assert [part.image(i)[0, 0, 0] for i in range(3)] == [1, 3, 5]
    np.testing.assert_allclose(part.timestamps, [0.1, 0.3, 0.5])
    np.testing.assert_allclose(part.poses[:, 2, 3], [1, 3, 5])
    with pytest.raises(ValueError, match="stride"):
        Strided(src, 0)


def test_metadata_is_checked_when_the_source_is_made() -> None:
    with pytest.raises(DataError, match="frame 3 .* does not come after frame 2"):
        Constant(stamps=np.array([0.0, 0.1, 0.2, 0.2, 0.4, 0.5]))
    with pytest.raises(ShapeError, match="expected 6 poses"):

        class Bad(Constant):
            def __init__(self) -> None:
                Source.__init__(
                    self,
                    name="bad",
                    K=np.eye(3),
                    timestamps=np.arange(6.0),
                    poses=np.zeros((5, 4, 4)),
                    image_size=(8, 10),
                )

        Bad()


def test_resizing_a_render_equals_rendering_at_the_smaller_size() -> None:
    big = SyntheticSource(seed=1, length=10, height=128, width=416)
    small = SyntheticSource(seed=1, length=10, height=64, width=208)
    resized = Resized(big, 64, 208)
    # K scales with the pixel-area convention: the principal point stays at the image centre.
    np.testing.assert_allclose(resized.K, kitti_like_intrinsics(64, 208), atol=1e-12)
    # The images differ in fine texture (area averaging vs the renderer's own anti-aliasing), but
    # are aligned: much closer than the same render shifted by one pixel.
    direct, shrunk = small.image(4).astype(float), resized.image(4).astype(float)
    for axis in (0, 1):
        assert np.abs(direct - shrunk).mean() < 0.7 * np.abs(np.roll(direct, 1, axis=axis) - shrunk).mean()


def test_read_image_colour_order_and_grey(tmp_path: Path) -> None:
    bgr = np.zeros((4, 5, 3), np.uint8)
    bgr[..., 2] = 200  # red in OpenCV's BGR
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    assert read_image(tmp_path / "c.png")[0, 0].tolist() == [200, 0, 0]
    cv2.imwrite(str(tmp_path / "g.png"), np.full((4, 5), 77, np.uint8))
    grey = read_image(tmp_path / "g.png")
    assert grey.shape == (4, 5, 3) and (grey == 77).all()


def test_read_image_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="image file not found"):
        read_image(tmp_path / "none.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DataError, match="empty"):
        read_image(tmp_path / "empty.png")
    cv2.imwrite(str(tmp_path / "a.png"), np.random.default_rng(0).integers(0, 255, (30, 30, 3), dtype=np.uint8))
    data = (tmp_path / "a.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[:-20])
    with pytest.raises(DataError, match=r"cut\.png: truncated PNG"):
        read_image(tmp_path / "cut.png")
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((30, 30, 3), np.uint8))
    (tmp_path / "cut.jpg").write_bytes((tmp_path / "a.jpg").read_bytes()[:-30])
    with pytest.raises(DataError, match=r"cut\.jpg: truncated JPEG"):
        read_image(tmp_path / "cut.jpg")
    (tmp_path / "text.png").write_bytes(b"definitely not an image")
    with pytest.raises(DataError, match=r"text\.png: cannot decode"):
        read_image(tmp_path / "text.png")
    cv2.imwrite(str(tmp_path / "deep.png"), np.zeros((4, 4), np.uint16))
    with pytest.raises(DataError, match="8-bit"):
        read_image(tmp_path / "deep.png")


def test_resized_synthetic_depth_follows_the_images():
    from envs.sources import Resized, SyntheticSource

    native = SyntheticSource(seed=2, length=3, height=96, width=320)
    small = Resized(native, 48, 160)
    assert small.has_depth
    depth = small.depth(1)
    assert depth.shape == (48, 160)
    # nearest neighbour: every value is one of the native map's exact depths
    assert np.isin(depth, native.depth(1)).all()


def test_depth_of_a_source_without_depth_is_a_clear_error(shared_data):
    from envs.sources import KittiOdometry
    from ltmvo.errors import DataError

    src = KittiOdometry(shared_data / "kitti_odometry", "06", camera=0)
    assert not src.has_depth
    with pytest.raises(DataError, match="no depth ground truth"):
        src.depth(0)
