"""Video files: frame count, order, seeking back, intrinsics from K or a field of view, errors."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from envs.sources import VideoFile
from ltmvo.errors import DataError

N, H, W = 12, 64, 80


def write_video(path: Path) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (W, H))
    assert writer.isOpened(), "no MJPG encoder in this OpenCV build"
    for i in range(N):
        frame = np.full((H, W, 3), 40, dtype=np.uint8)
        frame[20:40, 5 * i : 5 * i + 10] = (0, 0, 255)  # a red bar (BGR) moving right
        writer.write(frame)
    writer.release()
    return path


def _bar_column(image: np.ndarray) -> float:
    """Left edge of the red bar (its centre minus half its 10 px width), from its centroid."""
    red = image[25:35, :, 0].astype(float) - image[25:35, :, 2].astype(float)
    columns = np.flatnonzero(red.mean(axis=0) > 100)
    return float(columns.mean() - 4.5)


def test_frames_in_order_and_back_again(tmp_path: Path) -> None:
    src = VideoFile(write_video(tmp_path / "clip.avi"), fov_deg=90.0)
    assert len(src) == N and not src.has_ground_truth and src.image_size == (H, W)
    columns = [_bar_column(src.image(i)) for i in range(N)]
    np.testing.assert_allclose(columns, 5 * np.arange(N), atol=1.0)  # RGB order: the bar is red
    assert abs(_bar_column(src.image(3)) - 15) <= 1.0  # earlier frame: reopens and skips ahead
    assert abs(_bar_column(src[-1].image) - 5 * (N - 1)) <= 1.0
    stamps = src.timestamps
    assert np.all(np.diff(stamps) > 0)
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-3)
    src.close()
    assert abs(_bar_column(src.image(6)) - 30) <= 1.0


def test_a_frame_read_twice_in_a_row_is_decoded_once(tmp_path: Path, monkeypatch) -> None:
    """Predict reads each frame twice, streamed and then at its own size for the road: the second
    read neither reopens the video nor decodes it from the start again."""
    src = VideoFile(write_video(tmp_path / "clip.avi"), fov_deg=90.0)
    opened = []
    real_open = src._open
    monkeypatch.setattr(src, "_open", lambda: opened.append(1) or real_open())
    for i in range(N):
        first, again = src.image(i), src.image(i)
        np.testing.assert_array_equal(first, again)
        first[:] = 0  # a new array each time: writing into one changes neither the other nor the memo
        assert abs(_bar_column(src.image(i)) - 5 * i) <= 1.0
    assert len(opened) == 1


def test_intrinsics_from_fov_or_given(tmp_path: Path) -> None:
    path = write_video(tmp_path / "clip.avi")
    f = 0.5 * W / math.tan(math.radians(30.0))
    np.testing.assert_allclose(VideoFile(path, fov_deg=60.0).K, [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    K = np.array([[70.0, 0, 40.0], [0, 70.0, 30.0], [0, 0, 1]])
    np.testing.assert_array_equal(VideoFile(path, K=K).K, K)
    with pytest.raises(ValueError, match="exactly one of K"):
        VideoFile(path)
    with pytest.raises(ValueError, match="exactly one of K"):
        VideoFile(path, K=K, fov_deg=60.0)
    with pytest.raises(ValueError, match="fov_deg"):
        VideoFile(path, fov_deg=200.0)


def test_pickles_without_the_open_capture(tmp_path: Path) -> None:
    src = VideoFile(write_video(tmp_path / "clip.avi"), fov_deg=60.0)
    first = src.image(4)
    clone = pickle.loads(pickle.dumps(src))
    np.testing.assert_array_equal(clone.image(4), first)


def test_missing_or_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="video file not found"):
        VideoFile(tmp_path / "none.avi", fov_deg=60.0)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 10)
    with pytest.raises(DataError, match="junk.avi"):
        VideoFile(junk, fov_deg=60.0)


def test_a_text_file_is_refused_before_ffmpeg_reads_it_as_frames(tmp_path: Path) -> None:
    for name, text in (("notes.txt", "a line of notes\n" * 40), ("ansi.mp4", "\x1b[31mred\x1b[0m text\n" * 40)):
        (tmp_path / name).write_text(text)
        with pytest.raises(DataError, match=rf"{name}: a text file, not a video"):
            VideoFile(tmp_path / name, fov_deg=60.0)
    assert len(VideoFile(write_video(tmp_path / "clip.avi"), fov_deg=60.0)) == N  # binary: read


def test_a_motion_jpeg_video_whose_frame_size_changes_is_refused_naming_the_frames(tmp_path: Path) -> None:
    from envs.sources.video import jpeg_size

    rng = np.random.default_rng(0)
    stream = b""
    for i in range(16):
        height, width = (120, 160) if 6 <= i < 12 else (96, 320)
        encoded = cv2.imencode(".jpg", (rng.random((height, width, 3)) * 255).astype(np.uint8))[1].tobytes()
        assert jpeg_size(encoded) == (height, width)
        stream += encoded
    (tmp_path / "mixed.mjpeg").write_bytes(stream)
    with pytest.raises(DataError, match=r"mixed\.mjpeg: the frame size changes .* frames 6-11 are not 320x96"):
        VideoFile(tmp_path / "mixed.mjpeg", fov_deg=60.0)
    assert jpeg_size(b"not a jpeg") is None
    same = b"".join(cv2.imencode(".jpg", np.full((96, 320, 3), 9 * i, np.uint8))[1].tobytes() for i in range(8))
    (tmp_path / "same.mjpeg").write_bytes(same)
    assert len(VideoFile(tmp_path / "same.mjpeg", fov_deg=60.0)) == 8


def test_a_frame_decoded_at_another_size_is_refused_when_read(tmp_path: Path) -> None:
    """A decoder that gives a frame its own size (not the first frame's) is refused, naming it."""
    video = VideoFile(write_video(tmp_path / "clip.avi"), fov_deg=60.0)

    class _Resized:
        def grab(self) -> bool:
            return True

        def read(self):
            return True, np.zeros((10, 20, 3), np.uint8)

        def release(self) -> None:
            pass

    video._open = _Resized  # the capture of a stream whose size changes at frame 3
    with pytest.raises(DataError, match=r"clip\.avi: the frame size changes within the video: frame 3 is 20x10"):
        video.image(3)
