"""ltmvo.road_scale: a pose stream made metric step by step from the road and the camera height."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.sources.synthetic import SyntheticSource
from envs.sources.synthetic.path import CAMERA_HEIGHT
from ltmvo.errors import ShapeError
from ltmvo.evaluation.trajectory import relative_poses
from ltmvo.geometry import se3_numpy
from ltmvo.road_scale import RoadScale


@pytest.fixture(scope="module")
def drive():
    """RGB frames of a synthetic drive (a flat road 1.65 m below the camera), K, the exact steps.

    The camera pitches and rolls with the drive (up to about half a degree), which a level road
    model does not know: single steps are off by up to about 10 %, their median is not."""
    source = SyntheticSource(seed=3, length=20, height=96, width=320)
    return [source.image(i) for i in range(len(source))], source.K, relative_poses(source.poses)


def _true_normals(source_poses: np.ndarray) -> list[np.ndarray]:
    """The road's unit normal (world +y, the ground's down) in each camera's own frame."""
    return [pose[:3, :3].T @ np.array([0.0, 1.0, 0.0]) for pose in source_poses]


def _stream(scale: RoadScale, frames, K, poses) -> np.ndarray:
    scale.reset(frames[0])
    steps = [scale.step(frames[t], K, poses[t - 1]).astype(np.float64) for t in range(1, len(frames))]
    return np.stack([se3_numpy.from_vec(step) for step in steps])


@settings(max_examples=3, deadline=None)
@given(unit=st.floats(0.01, 100.0))
def test_a_known_scale_is_recovered_on_synthetic_frames_within_5_percent(drive, unit):
    """The exact poses in an arbitrary unit (translations times ``unit``): the steps come back in
    metres, the median within 5 % and each within 15 %, rotations unchanged."""
    frames, K, steps = drive
    scaled = steps.copy()
    scaled[:, :3, 3] *= unit
    scale = RoadScale(CAMERA_HEIGHT)
    metric = _stream(scale, frames, K, [se3_numpy.to_vec(T) for T in scaled])
    ratios = np.linalg.norm(metric[:, :3, 3], axis=1) / np.linalg.norm(steps[:, :3, 3], axis=1)
    assert np.median(ratios) == pytest.approx(1.0, abs=0.05)
    assert np.all(np.abs(ratios - 1.0) < 0.15), ratios
    assert scale.metres_per_unit * unit == pytest.approx(1.0, abs=0.05)
    np.testing.assert_allclose(metric[:, :3, :3], steps[:, :3, :3], atol=1e-5)
    assert scale.fallbacks == 0


def test_the_road_normal_of_each_step_removes_the_level_roads_error(drive):
    """Given each step's true road normal (the camera's pitch and roll on the road), every step is
    within 4 % of the truth (the level road's: 15 %); the rest is the camera's height changing by
    a few centimetres."""
    frames, K, steps = drive
    poses = SyntheticSource(seed=3, length=20, height=96, width=320).poses
    scale = RoadScale(CAMERA_HEIGHT)
    scale.reset(frames[0])
    normals = _true_normals(poses)
    metric = [scale.step(frames[t], K, se3_numpy.to_vec(steps[t - 1]), normal=normals[t - 1]) for t in range(1, 20)]
    ratios = np.linalg.norm(np.stack(metric)[:, 3:], axis=1) / np.linalg.norm(steps[:, :3, 3], axis=1)
    assert np.all(np.abs(ratios - 1.0) < 0.04), ratios


def test_a_frame_without_road_keeps_its_step_times_the_running_ratio(drive):
    """A textureless frame pair: its own translation times the median ratio of the frames before."""
    frames, K, steps = drive
    blank = np.full_like(frames[0], 90)
    unit = 0.2
    vectors = [se3_numpy.to_vec(T) * np.array([1, 1, 1, unit, unit, unit]) for T in steps]
    scale = RoadScale(CAMERA_HEIGHT)
    scale.reset(frames[0])
    for t in range(1, 4):
        scale.step(frames[t], K, vectors[t - 1])
    running = scale.metres_per_unit
    scale.step(blank, K, vectors[3])
    kept = scale.step(blank, K, vectors[4])
    assert scale.fallbacks == 2 and math.isnan(scale.ratios[-1])
    np.testing.assert_allclose(kept[3:], vectors[4][3:] * running, rtol=1e-5)
    assert running * unit == pytest.approx(1.0, abs=0.1)


def test_the_stream_must_start_and_keep_its_size(drive):
    frames, K, steps = drive
    scale = RoadScale(CAMERA_HEIGHT)
    with pytest.raises(RuntimeError, match="reset"):
        scale.step(frames[1], K, se3_numpy.to_vec(steps[0]))
    scale.reset(frames[0])
    with pytest.raises(ShapeError, match="image"):
        scale.step(frames[1][:40], K, se3_numpy.to_vec(steps[0]))
    with pytest.raises(ValueError, match="camera_height_m"):
        RoadScale(0.0)
