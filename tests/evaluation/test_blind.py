"""ltmvo.evaluation.blind and the closed-form alignment of collinear estimates it needs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ltmvo.evaluation import score_trajectory
from ltmvo.evaluation.blind import constant_depth, straight_line
from ltmvo.evaluation.metrics import align_trajectory, ate


def _bend(n: int = 60) -> np.ndarray:
    """A road that runs ahead and bends left, with a slight climb: not collinear, not planar."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    t = np.arange(n, dtype=float)
    poses[:, 2, 3] = 1.5 * t
    poses[:, 0, 3] = 0.004 * t**2
    poses[:, 1, 3] = 0.1 * np.sin(t / 7.0)
    return poses


def test_straight_line_runs_along_the_first_optical_axis_at_the_mean_speed():
    gt = _bend()
    line = straight_line(gt)
    np.testing.assert_allclose(line[0], np.eye(4))
    steps = np.diff(line[:, :3, 3], axis=0)
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    np.testing.assert_allclose(steps, np.tile([0.0, 0.0, path / 59], (59, 1)))
    np.testing.assert_allclose(line[:, :3, :3], np.tile(np.eye(3), (60, 1, 1)))


def test_the_straight_line_is_scored_and_sits_between_the_truth_and_the_still_camera():
    gt = _bend()
    scores = score_trajectory(gt, straight_line(gt))
    assert 0.0 < scores["ate_m"] < scores["still_camera_ate_m"]
    assert math.isfinite(scores["t_rel_percent"]) and scores["t_rel_percent"] > 0
    # the least-squares line through the true positions, with positions in the line's own spacing
    u = np.arange(60.0)
    design = np.stack([np.ones(60), u], 1)
    coef, *_ = np.linalg.lstsq(design, gt[:, :3, 3], rcond=None)
    expected = np.sqrt(((gt[:, :3, 3] - design @ coef) ** 2).sum(1).mean())
    assert scores["ate_m"] == pytest.approx(expected, rel=1e-9)
    # a constant motion correlates with nothing
    assert math.isnan(scores["motion_correlation"]["translation"])


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    st.floats(0.05, 20.0),
    st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
    st.lists(st.floats(-2.0, 2.0), min_size=12, max_size=12),
)
def test_a_collinear_estimate_is_aligned_exactly_onto_a_similar_line(rotvec, scale, offset, steps):
    """A line mapped by any similarity is recovered: the ATE is zero, and the scale is the map's."""
    u = np.cumsum(np.abs(steps) + 0.1)
    direction = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    est = np.tile(np.eye(4), (12, 1, 1))
    est[:, :3, 3] = u[:, None] * direction + 1.0
    R = Rotation.from_rotvec(rotvec).as_matrix()
    gt = est.copy()
    gt[:, :3, :3] = R
    gt[:, :3, 3] = scale * est[:, :3, 3] @ R.T + np.asarray(offset)
    aligned, alignment = align_trajectory(gt, est, align="sim3")
    np.testing.assert_allclose(aligned[:, :3, 3], gt[:, :3, 3], atol=1e-6 * (1 + scale * u.max()))
    assert alignment.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(alignment.rotation @ alignment.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(alignment.rotation) == pytest.approx(1.0)
    # without scale the direction is the same and the length is the estimate's own
    se3, _ = align_trajectory(gt, est, align="se3")
    assert ate(gt, se3, align="none") >= ate(gt, aligned, align="none") - 1e-9


def test_a_line_backwards_is_turned_half_round():
    gt = np.tile(np.eye(4), (10, 1, 1))
    gt[:, 2, 3] = -2.0 * np.arange(10.0)  # a line too: the alignment needs only the estimate's to be one
    est = np.tile(np.eye(4), (10, 1, 1))
    est[:, 2, 3] = np.arange(10.0)
    aligned, alignment = align_trajectory(gt, est, align="sim3")
    assert alignment.rotation @ np.array([0.0, 0.0, 1.0]) == pytest.approx(np.array([0.0, 0.0, -1.0]))
    assert alignment.scale == pytest.approx(2.0) and ate(gt, aligned, align="none") < 1e-9


def test_constant_depth_is_one_depth_shaped_like_each_map():
    maps = constant_depth([np.random.rand(4, 6) * 10, np.random.rand(2, 3)])
    assert [m.shape for m in maps] == [(4, 6), (2, 3)]
    assert all((m == 1.0).all() and m.dtype == np.float32 for m in maps)
