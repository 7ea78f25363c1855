"""Trajectories: chaining, KITTI/TUM files, evo conversions and TUM association."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from evo.core import sync
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ltmvo.errors import DataError, ShapeError
from ltmvo.evaluation.trajectory import (
    associate,
    chain,
    check_poses,
    from_evo,
    read_trajectory,
    relative_poses,
    to_evo,
    write_trajectory,
)


def random_poses(seed: int, n: int, rot_scale: float = 1.0, trans_scale: float = 5.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=rot_scale, size=(n, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(scale=trans_scale, size=(n, 3))
    return poses


def reference_associate(a: np.ndarray, b: np.ndarray, max_diff: float, offset: float) -> list[tuple[int, int]]:
    """TUM associate.py, written plainly: all pairs below max_diff, sorted, accepted greedily."""
    diff = np.abs(a[:, None] - (b[None, :] + offset))
    ia, ib = np.nonzero(diff < max_diff)
    candidates = sorted((diff[i, j], a[i], b[j], i, j) for i, j in zip(ia, ib))
    free_a, free_b, matches = set(range(a.size)), set(range(b.size)), []
    for _, _, _, i, j in candidates:
        if i in free_a and j in free_b:
            free_a.discard(i)
            free_b.discard(j)
            matches.append((int(i), int(j)))
    return sorted(matches, key=lambda m: (a[m[0]], b[m[1]]))


# ---------------------------------------------------------------------------------------------
# chain / relative_poses


def test_chain_forward_motion_by_hand():
    # The world moves 1 m towards the camera each frame (X_t = X_{t-1} - e_z): the camera drives +z.
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 2, 3] = -1.0
    P = chain(T)
    assert P.shape == (4, 4, 4)
    np.testing.assert_allclose(P[:, :3, 3], [[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3]])
    np.testing.assert_allclose(P[:, :3, :3], np.tile(np.eye(3), (4, 1, 1)))


def test_chain_turn_then_drive_by_hand():
    # Turn left by 90 degrees about -y (y points down in camera coordinates), then drive 1 m forward:
    # the new forward direction is the old -x.
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec([0.0, np.pi / 2, 0.0]).as_matrix().T  # T = R_{cam1 in cam0}^T
    drive = np.eye(4)
    drive[2, 3] = -1.0
    P = chain(np.stack([turn, drive]))
    np.testing.assert_allclose(P[2, :3, 3], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(P[1, :3, :3] @ [0, 0, 1], [1.0, 0.0, 0.0], atol=1e-12)


def test_chain_empty_gives_the_origin():
    P = chain(np.zeros((0, 4, 4)))
    np.testing.assert_array_equal(P, np.eye(4)[None])


def test_chain_rejects_bad_shape():
    with pytest.raises(ShapeError, match="T_rel"):
        chain(np.zeros((3, 3, 4)))


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 30))
def test_chain_and_relative_poses_invert_each_other(seed, n):
    T = random_poses(seed, n, rot_scale=0.3, trans_scale=1.0)
    P = chain(T)
    np.testing.assert_allclose(relative_poses(P), T, atol=1e-10)
    start = random_poses(seed + 1, 1)[0]
    world = start @ P  # any trajectory: chain(relative) re-expresses it in its first frame
    np.testing.assert_allclose(chain(relative_poses(world)), np.linalg.inv(world[0]) @ world, atol=1e-9)


def test_chain_accepts_torch_and_returns_torch():
    T = random_poses(3, 12, rot_scale=0.2, trans_scale=1.0)
    P_torch = chain(torch.from_numpy(T))
    assert isinstance(P_torch, torch.Tensor) and P_torch.dtype == torch.float64
    np.testing.assert_allclose(P_torch.numpy(), chain(T), atol=1e-12)
    P32 = chain(torch.from_numpy(T).float())
    assert P32.dtype == torch.float32
    np.testing.assert_allclose(P32.numpy(), chain(T), atol=1e-4)


# ---------------------------------------------------------------------------------------------
# check_poses


def test_check_poses_accepts_3x4_and_evo():
    P = random_poses(0, 5)
    np.testing.assert_array_equal(check_poses(P[:, :3, :], "P"), P)
    np.testing.assert_allclose(check_poses(PosePath3D(poses_se3=list(P)), "P"), P)


@pytest.mark.parametrize(
    ("mutate", "error", "pattern"),
    [
        (lambda P: P[:, :2], ShapeError, r"P: expected poses of shape"),
        (lambda P: P[:0], ShapeError, r"N >= 1"),
        (lambda P: np.where(np.arange(4)[:, None, None] == 2, np.nan, P), DataError, r"pose 2 .*NaN"),
        (lambda P: P * np.array([1, 1, 1, 1.0])[None, :, None] * 1.05, DataError, r"bottom row|not rigid"),
        (
            lambda P: np.concatenate([P[:1], P[1:2] @ np.diag([1.1, 1.0, 1.0, 1.0]), P[2:]]),
            DataError,
            r"pose 1 .*not rigid",
        ),
        (lambda P: np.concatenate([P[:3], np.swapaxes(P[3:], 1, 2)]), DataError, r"pose 3 .*bottom row"),
    ],
)
def test_check_poses_rejects(mutate, error, pattern):
    with pytest.raises(error, match=pattern):
        check_poses(mutate(random_poses(1, 4)), "P")


# ---------------------------------------------------------------------------------------------
# files


def test_read_real_kitti_matches_evo(shared_data):
    path = shared_data / "trajectories" / "KITTI_00_gt.txt"
    poses, stamps = read_trajectory(path, "kitti")
    assert stamps is None
    assert poses.shape == (4541, 4, 4)
    np.testing.assert_allclose(poses, np.array(file_interface.read_kitti_poses_file(str(path)).poses_se3), atol=1e-15)


def test_read_real_tum_matches_evo(shared_data):
    path = shared_data / "trajectories" / "fr2_desk_groundtruth.txt"
    poses, stamps = read_trajectory(path, "tum")
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    assert poses.shape == (evo_traj.num_poses, 4, 4)
    np.testing.assert_array_equal(stamps, evo_traj.timestamps)
    np.testing.assert_allclose(poses, np.array(evo_traj.poses_se3), atol=1e-9)


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 20))
def test_kitti_write_then_read_is_identity(seed, n):
    poses = random_poses(seed, n)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_trajectory(Path(tmp) / "sub" / "traj.txt", poses, "kitti")
        back, stamps = read_trajectory(path, "kitti")
        assert os.listdir(path.parent) == ["traj.txt"]  # no temporary file left behind
    assert stamps is None
    np.testing.assert_array_equal(back, poses)


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 20))
def test_tum_write_then_read_is_identity(seed, n):
    poses = random_poses(seed, n)
    stamps = 1.3e9 + np.cumsum(np.random.default_rng(seed).uniform(0.01, 0.1, n))
    with tempfile.TemporaryDirectory() as tmp:
        back, back_stamps = read_trajectory(write_trajectory(Path(tmp) / "t.txt", poses, "tum", stamps), "tum")
    np.testing.assert_array_equal(back_stamps, stamps)
    np.testing.assert_allclose(back, poses, atol=1e-12)


def test_write_is_atomic_when_replace_fails(tmp_path, monkeypatch):
    path = tmp_path / "traj.txt"
    write_trajectory(path, random_poses(0, 3), "kitti")
    before = path.read_text()

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_trajectory(path, random_poses(1, 5), "kitti")
    assert path.read_text() == before
    assert os.listdir(tmp_path) == ["traj.txt"]


def test_write_argument_errors(tmp_path):
    poses = random_poses(0, 3)
    with pytest.raises(ValueError, match="stamps"):
        write_trajectory(tmp_path / "a.txt", poses, "kitti", stamps=np.arange(3.0))
    with pytest.raises(ValueError, match="stamps"):
        write_trajectory(tmp_path / "a.txt", poses, "tum")
    with pytest.raises(ShapeError, match="stamps"):
        write_trajectory(tmp_path / "a.txt", poses, "tum", stamps=np.arange(2.0))
    with pytest.raises(ValueError, match="fmt"):
        write_trajectory(tmp_path / "a.txt", poses, "euroc")
    assert not list(tmp_path.iterdir())


KITTI_LINE = "1 0 0 0 0 1 0 0 0 0 1 0"


@pytest.mark.parametrize(
    ("fmt", "lines", "bad_line", "pattern"),
    [
        ("kitti", [KITTI_LINE, KITTI_LINE, "1 0 0 0 0 1 0 0 0 0 1"], 3, "expected 12 numbers"),
        ("kitti", [KITTI_LINE, "", "1 0 0 0 0 1 0 0 0 0 x 0"], 3, "not a number"),
        ("kitti", [KITTI_LINE, "1 0 0 0 0 1 0 0 0 0 nan 0"], 2, "NaN"),
        ("kitti", [KITTI_LINE, "2 0 0 0 0 1 0 0 0 0 1 0"], 2, "not in SO\\(3\\)"),
        ("tum", ["# t x y z qx qy qz qw", "1.0 0 0 0 0 0 0 1", "2.0 0 0 0 0 0 0 0"], 3, "zero quaternion"),
        ("tum", ["1.0 0 0 0 0 0 0 1", "2.0 0 0 0 0 0 1"], 2, "expected 8 numbers"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path, fmt, lines, bad_line, pattern):
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=pattern) as info:
        read_trajectory(path, fmt)
    assert f"{path}:{bad_line}:" in str(info.value)


def test_empty_file_is_an_error(tmp_path):
    path = tmp_path / "empty.txt"
    path.write_text("# only a comment\n\n")
    with pytest.raises(DataError, match="no poses"):
        read_trajectory(path, "tum")


def test_tum_comments_and_commas(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("# header\n1.5,1,2,3,0,0,0,1  # trailing comment\n2.5 4 5 6 0 0 0 2\n")
    poses, stamps = read_trajectory(path, "tum")
    np.testing.assert_array_equal(stamps, [1.5, 2.5])
    np.testing.assert_array_equal(poses[:, :3, 3], [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(poses[1, :3, :3], np.eye(3))  # the quaternion is normalised


# ---------------------------------------------------------------------------------------------
# evo conversions


def test_evo_round_trip():
    poses = random_poses(5, 7)
    path = to_evo(poses)
    assert type(path) is PosePath3D
    back, stamps = from_evo(path)
    assert stamps is None
    np.testing.assert_allclose(back, poses, atol=1e-12)
    traj = to_evo(poses, np.arange(7.0), name="est")
    assert isinstance(traj, PoseTrajectory3D) and traj.name == "est"
    back, stamps = from_evo(traj)
    np.testing.assert_array_equal(stamps, np.arange(7.0))
    np.testing.assert_allclose(back, poses, atol=1e-12)
    with pytest.raises(TypeError, match="traj"):
        from_evo(poses)


# ---------------------------------------------------------------------------------------------
# association


def test_associate_real_fr2_desk_matches_tum_and_evo(shared_data):
    folder = shared_data / "trajectories"
    _, gt_stamps = read_trajectory(folder / "fr2_desk_groundtruth.txt", "tum")
    _, est_stamps = read_trajectory(folder / "fr2_desk_ORB_kf_mono.txt", "tum")
    idx_gt, idx_est = associate(gt_stamps, est_stamps, max_diff=0.02)
    assert list(zip(idx_gt.tolist(), idx_est.tolist())) == reference_associate(gt_stamps, est_stamps, 0.02, 0.0)
    assert idx_gt.size > 100
    assert np.all(np.abs(gt_stamps[idx_gt] - est_stamps[idx_est]) < 0.02)
    # evo's nearest-neighbour matching agrees on these files (it need not in general).
    evo_est, evo_gt = sync.matching_time_indices(est_stamps, gt_stamps, max_diff=0.02)
    assert sorted(zip(evo_gt, evo_est)) == sorted(zip(idx_gt.tolist(), idx_est.tolist()))


@given(
    a=st.lists(st.floats(0, 10, allow_nan=False), min_size=0, max_size=25),
    b=st.lists(st.floats(0, 10, allow_nan=False), min_size=0, max_size=25),
    max_diff=st.floats(0.01, 1.0),
    offset=st.floats(-0.5, 0.5),
)
def test_associate_matches_the_tum_definition(a, b, max_diff, offset):
    a_arr, b_arr = np.array(a, dtype=np.float64), np.array(b, dtype=np.float64)
    idx_a, idx_b = associate(a_arr, b_arr, max_diff=max_diff, offset=offset)
    expected = reference_associate(a_arr, b_arr, max_diff, offset)
    assert sorted(zip(idx_a.tolist(), idx_b.tolist())) == sorted(expected)
    assert len(set(idx_a.tolist())) == idx_a.size and len(set(idx_b.tolist())) == idx_b.size


def test_associate_is_one_to_one_where_nearest_neighbour_is_not():
    # Both estimate stamps are within max_diff of gt stamp 1.0 only. TUM's matching is one-to-one:
    # the closer one gets it and the other stays unmatched; evo's nearest neighbour uses 1.0 twice.
    gt, est = np.array([1.0, 1.05]), np.array([1.001, 1.004])
    idx_a, idx_b = associate(gt, est, max_diff=0.02)
    assert idx_a.tolist() == [0] and idx_b.tolist() == [0]
    evo_est, evo_gt = sync.matching_time_indices(est, gt, max_diff=0.02)
    assert evo_gt == [0, 0] and evo_est == [0, 1]
    with pytest.raises(ValueError, match="max_diff"):
        associate(gt, est, max_diff=0.0)
