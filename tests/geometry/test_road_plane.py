"""ltmvo.geometry.road_plane: the plane-induced homography, and step lengths in metres from the road."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.sources.synthetic import SyntheticSource
from envs.sources.synthetic.path import CAMERA_HEIGHT
from ltmvo.errors import ShapeError
from ltmvo.evaluation.trajectory import relative_poses
from ltmvo.geometry import se3
from ltmvo.geometry.road_plane import RoadSearch, plane_homography, road_step

K = torch.tensor([[120.0, 0.0, 159.5], [0.0, 120.0, 47.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


@pytest.fixture(scope="module")
def drive():
    """Grey frames of a synthetic drive over a flat road 1.65 m below the camera, its exact
    relative poses T_{t-1->t}, and each frame's road normal and height in its own camera."""
    source = SyntheticSource(seed=9, length=9, height=96, width=320)
    frames = [torch.from_numpy(source.image(i).astype(np.float32).mean(axis=2) / 255) for i in range(len(source))]
    poses = source.poses
    normals = [poses[i, :3, :3].T @ np.array([0.0, 1.0, 0.0]) for i in range(len(source))]
    heights = [CAMERA_HEIGHT - poses[i, 1, 3] for i in range(len(source))]
    return frames, relative_poses(poses), normals, heights, torch.as_tensor(source.K, dtype=torch.float32)


@settings(max_examples=40, deadline=None)
@given(
    omega=st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3),
    v=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    point=st.tuples(st.floats(-8.0, 8.0), st.floats(2.0, 40.0)),
    height=st.floats(0.5, 3.0),
    tilt=st.floats(-0.2, 0.2),
)
def test_the_homography_maps_a_plane_point_as_the_camera_does(omega, v, point, height, tilt):
    """A point X_a on n . X = h, seen in a at p_a and in b at p_b = K (R X_a + t): H p_a ~ p_b."""
    T = se3.exp(torch.tensor([[*omega, *v]], dtype=torch.float64))
    n = torch.tensor([0.0, math.cos(tilt), math.sin(tilt)], dtype=torch.float64)
    x, z = point
    y = (height - n[0] * x - n[2] * z) / n[1]  # on the plane
    X_a = torch.tensor([x, float(y), z], dtype=torch.float64)
    X_b = T[0, :3, :3] @ X_a + T[0, :3, 3]
    if X_b[2] < 0.5:
        return  # behind camera b: no image
    p_a, p_b = K @ X_a, K @ X_b
    H = plane_homography(K, T[:, :3, :3], T[:, :3, 3], n, height)[0]
    mapped = H @ p_a
    np.testing.assert_allclose((mapped[:2] / mapped[2]).numpy(), (p_b[:2] / p_b[2]).numpy(), atol=1e-6)


def test_the_true_step_is_found_with_the_true_road(drive):
    """Exact rotation, direction, road normal and height: every step within 2 % of the truth."""
    frames, steps, normals, heights, K_frames = drive
    for t in range(1, len(frames)):
        R, true = steps[t - 1, :3, :3], steps[t - 1, :3, 3]
        found = road_step(
            frames[t - 1], frames[t], K_frames, torch.as_tensor(R, dtype=torch.float32),
            torch.as_tensor(true, dtype=torch.float32), float(heights[t - 1]),
            normal=torch.as_tensor(normals[t - 1], dtype=torch.float32),
        )  # fmt: skip
        assert found.step_m == pytest.approx(float(np.linalg.norm(true)), rel=0.02), t


def test_a_direction_turned_on_the_road_is_turned_back(drive):
    """The true direction turned by 3 degrees about the road's normal: the heading search turns it
    back (the grid's 1-degree spacing), and the step stays within 2 % of the truth."""
    frames, steps, normals, heights, K_frames = drive
    turn = math.radians(3.0)
    headings = []
    for t in range(1, len(frames)):
        n = torch.as_tensor(normals[t - 1], dtype=torch.float32)
        true = torch.as_tensor(steps[t - 1, :3, 3], dtype=torch.float32)
        turned = (
            true * math.cos(turn)
            + torch.linalg.cross(n, true) * math.sin(turn)
            + n * torch.dot(n, true) * (1 - math.cos(turn))
        )
        R = torch.as_tensor(steps[t - 1, :3, :3], dtype=torch.float32)
        found = road_step(frames[t - 1], frames[t], K_frames, R, turned, float(heights[t - 1]), normal=n)
        assert found.step_m == pytest.approx(float(true.norm()), rel=0.02), t
        headings.append(math.degrees(found.heading_rad))
    assert np.median(headings) == pytest.approx(-3.0, abs=0.6), headings
    assert max(abs(h + 3.0) for h in headings) <= 1.05, headings
    kept = road_step(frames[0], frames[1], K_frames, torch.eye(3), torch.tensor([0.0, 0, 1]), 1.65,
                     search=RoadSearch(max_heading_rad=0.0))  # fmt: skip
    assert kept.heading_rad == 0.0


def test_the_step_does_not_depend_on_the_estimates_unit(drive):
    """Only the direction of the estimate's translation enters: any unit gives the same metres."""
    frames, steps, _, _, K_frames = drive
    R = torch.as_tensor(steps[0, :3, :3], dtype=torch.float32)
    t = torch.as_tensor(steps[0, :3, 3], dtype=torch.float32)
    metres = [road_step(frames[0], frames[1], K_frames, R, t * unit, 1.65).step_m for unit in (1.0, 0.013, 70.0)]
    assert metres[0] == pytest.approx(float(np.linalg.norm(steps[0, :3, 3])), rel=0.1)
    assert metres[1] == pytest.approx(metres[0], rel=1e-4) and metres[2] == pytest.approx(metres[0], rel=1e-4)


def test_a_textureless_road_or_a_still_estimate_gives_no_step(drive):
    frames, steps, _, _, K_frames = drive
    R = torch.as_tensor(steps[0, :3, :3], dtype=torch.float32)
    flat = torch.full_like(frames[0], 0.4)
    assert math.isnan(road_step(flat, flat, K_frames, R, torch.tensor([0.0, 0.0, 1.0]), 1.65).step_m)
    assert math.isnan(road_step(frames[0], frames[1], K_frames, R, torch.zeros(3), 1.65).step_m)


def test_a_step_beyond_the_search_gives_none(drive):
    """The true step is about 0.8 m: a search up to 0.4 m ends on its bound, so finds none."""
    frames, steps, _, _, K_frames = drive
    R = torch.as_tensor(steps[0, :3, :3], dtype=torch.float32)
    t = torch.as_tensor(steps[0, :3, 3], dtype=torch.float32)
    short = RoadSearch(max_step_m=0.4)
    assert math.isnan(road_step(frames[0], frames[1], K_frames, R, t, 1.65, search=short).step_m)


def test_bad_input_is_named():
    image = torch.rand(40, 80)
    with pytest.raises(ShapeError, match="image_a"):
        road_step(image[None], image, K.float(), torch.eye(3), torch.ones(3), 1.65)
    with pytest.raises(ShapeError, match="image_b"):
        road_step(image, image[:20], K.float(), torch.eye(3), torch.ones(3), 1.65)
    with pytest.raises(ValueError, match="camera_height_m"):
        road_step(image, image, K.float(), torch.eye(3), torch.ones(3), -1.0)
    with pytest.raises(ValueError, match="step_spacing_m"):
        RoadSearch(max_step_m=1.0, step_spacing_m=0.5)
    with pytest.raises(ValueError, match="blur"):
        RoadSearch(blur=4)
    with pytest.raises(ValueError, match="max_heading_rad"):
        RoadSearch(max_heading_rad=-0.1)
