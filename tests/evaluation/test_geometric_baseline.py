"""The OpenCV frame-to-frame baseline: its pose convention, on synthetic views and the real KITTI clip."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ltmvo.errors import DataError, ShapeError
from ltmvo.evaluation.geometric_baseline import GeometricVO, geometric_vo, pose_from_correspondences
from ltmvo.evaluation.metrics import ate
from ltmvo.evaluation.trajectory import chain, read_trajectory, relative_poses
from ltmvo.geometry.se3_numpy import rigid_inverse

K_SYNTH = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def kitti_clip(root):
    """Frames 0..50 of KITTI 06 (grey), K of camera 0 from calib.txt's P0 row, and the GT poses."""
    seq = root / "kitti_odometry" / "sequences" / "06"
    rows = {
        line.split(":")[0]: line.split(":")[1] for line in (seq / "calib.txt").read_text().splitlines() if ":" in line
    }
    K = np.array(rows["P0"].split(), dtype=np.float64).reshape(3, 4)[:, :3]
    images = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((seq / "image_0").glob("*.png"))]
    gt, _ = read_trajectory(root / "kitti_odometry" / "poses" / "06.txt")
    return images, K, gt[: len(images)]


@pytest.fixture(scope="module")
def kitti_run(shared_data):
    images, K, gt = kitti_clip(shared_data)
    vo = GeometricVO()
    T = vo.run((image, K) for image in images)
    return images, K, gt, T, vo.statuses


def test_convention_on_synthetic_correspondences():
    # Points in front of camera t-1, moved by a known T_{t-1->t} with a clear rotation: the estimate
    # must be that T (not its inverse, not R^T), with a unit translation.
    rng = np.random.default_rng(0)
    X_prev = np.column_stack([rng.uniform(-4, 4, 300), rng.uniform(-2, 2, 300), rng.uniform(4, 20, 300)])
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_rotvec([0.03, -0.08, 0.02]).as_matrix()
    T_true[:3, 3] = [0.3, -0.1, -1.2]
    X_cur = X_prev @ T_true[:3, :3].T + T_true[:3, 3]
    project = lambda X: (X / X[:, 2:3]) @ K_SYNTH.T  # noqa: E731
    status, T = pose_from_correspondences(project(X_prev)[:, :2], project(X_cur)[:, :2], K_SYNTH)
    assert status == "ok"
    np.testing.assert_allclose(T[:3, :3], T_true[:3, :3], atol=1e-6)
    np.testing.assert_allclose(T[:3, 3], T_true[:3, 3] / np.linalg.norm(T_true[:3, 3]), atol=1e-5)


def test_kitti_clip_trajectory_is_accurate_and_drives_forward(kitti_run):
    _, _, gt, T, statuses = kitti_run
    assert T.shape == (len(gt) - 1, 4, 4)
    assert statuses == ["ok"] * (len(gt) - 1)
    np.testing.assert_allclose(np.linalg.norm(T[:, :3, 3], axis=1), 1.0)  # monocular: unit steps
    gt_rel = relative_poses(gt)
    cos = np.sum(T[:, :3, 3] * gt_rel[:, :3, 3], axis=1) / np.linalg.norm(gt_rel[:, :3, 3], axis=1)
    assert np.mean(cos > 0.99) > 0.9
    # The world moves towards the camera (t_z < 0), so the chained camera drives forward (+z).
    assert np.all(T[:, 2, 3] < -0.9)
    P = chain(T)
    assert P[-1, 2, 3] > 0.9 * (len(gt) - 1)
    path_length = np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))
    assert 55 < path_length < 65
    assert ate(gt, P, align="sim3") < 0.5  # < 1 % of the path
    # The same check rejects the inverted convention (Sim(3) alone would hide it on a straight road).
    inverted = rigid_inverse(T)
    cos_inverted = np.sum(inverted[:, :3, 3] * gt_rel[:, :3, 3], axis=1) / np.linalg.norm(gt_rel[:, :3, 3], axis=1)
    assert np.mean(cos_inverted > 0.99) == 0


def test_rgb_input_gives_the_grey_result(kitti_run):
    images, K, _, T, _ = kitti_run
    rgb = [np.repeat(image[:, :, None], 3, axis=2) for image in images[:3]]
    np.testing.assert_allclose(geometric_vo((image, K) for image in rgb), T[:2], atol=1e-9)


def test_degenerate_frames(kitti_run):
    images, K, _, T, _ = kitti_run
    blank = np.zeros_like(images[0])
    vo = GeometricVO()
    assert vo.step(images[0], K) is None
    first = vo.step(images[1], K)
    np.testing.assert_allclose(first, T[0])
    still = vo.step(images[1], K)  # the same image again: no motion
    np.testing.assert_array_equal(still, np.eye(4))
    vo.step(blank, K)
    lost = vo.step(blank, K)  # no corners at all: identity rotation, previous direction
    assert vo.statuses[1] == "no_motion" and vo.statuses[3] == "too_few_features"
    np.testing.assert_array_equal(lost[:3, :3], np.eye(3))
    np.testing.assert_allclose(lost[:3, 3], first[:3, 3])
    fresh = GeometricVO()
    fresh.step(blank, K)
    np.testing.assert_array_equal(fresh.step(blank, K), np.eye(4))  # no previous direction: zero


def test_bad_input(kitti_run):
    images, K, _, _, _ = kitti_run
    vo = GeometricVO()
    with pytest.raises(DataError, match="uint8"):
        vo.step(images[0].astype(np.float32) / 255, K)
    with pytest.raises(ShapeError, match="K"):
        vo.step(images[0], K[:2])
    vo.step(images[0], K)
    with pytest.raises(ShapeError, match="size changed"):
        vo.step(images[1][:, :600], K)
    with pytest.raises(DataError, match="two frames"):
        geometric_vo([(images[0], K)])
    with pytest.raises(ShapeError, match="pts_prev"):
        pose_from_correspondences(np.zeros((10, 2)), np.zeros((9, 2)), K)
