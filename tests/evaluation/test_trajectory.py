"""Trajectories: chaining, KITTI/TUM files, evo conversions and TUM association."""

from __future__ import annotations

import os
import tempfile
import time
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
    detect_format,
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
    # The file holds one timestamp twice (lines 10862 and 10863, poses 1.2 mm and 0.6 deg apart):
    # one instant sampled twice, read as one pose (the first), with a warning that names both lines.
    with pytest.warns(UserWarning, match="line 10863 repeats line 10862"):
        poses, stamps = read_trajectory(path, "tum")
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    keep = np.ones(evo_traj.num_poses, dtype=bool)
    repeated = np.flatnonzero(np.diff(evo_traj.timestamps) == 0)
    assert repeated.size == 1
    keep[repeated + 1] = False  # evo keeps both; the second one is dropped here
    assert poses.shape == (evo_traj.num_poses - 1, 4, 4)
    np.testing.assert_array_equal(stamps, evo_traj.timestamps[keep])
    np.testing.assert_allclose(poses, np.array(evo_traj.poses_se3)[keep], atol=1e-9)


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


TUM_LINE = "1.0 0 0 0 0 0 0 1"


@pytest.mark.parametrize(
    ("fmt", "line", "hint"),
    [("kitti", TUM_LINE, "looks like a TUM file .*--format tum"), ("tum", KITTI_LINE, "looks like a KITTI file")],
)
def test_the_other_formats_file_gets_a_hint(tmp_path, fmt, line, hint):
    path = tmp_path / "other.txt"
    path.write_text(line + "\n")
    with pytest.raises(DataError, match=hint) as info:
        read_trajectory(path, fmt)
    assert f"{path}:1:" in str(info.value)


def test_detect_format(tmp_path, shared_data):
    folder = shared_data / "trajectories"
    assert detect_format(folder / "KITTI_00_ORB.txt") == "kitti"
    assert detect_format(folder / "fr2_desk_ORB_kf_mono.txt") == "tum"
    path = tmp_path / "t.txt"
    path.write_text("# timestamp tx ty tz qx qy qz qw\n" + TUM_LINE + "\n")
    assert detect_format(path) == "tum"
    path.write_text("\n1 2 3\n")
    with pytest.raises(DataError, match=f"{path}:2: 3 numbers; expected 12 .*or 8"):
        detect_format(path)


def test_repeated_timestamp_with_another_pose_is_an_error_naming_both_lines(tmp_path):
    path = tmp_path / "dup.txt"
    path.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n1.0 5 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match="lines 2 and 4 have the same timestamp 1.0 but different poses") as info:
        read_trajectory(path, "tum")
    assert str(path) in str(info.value)
    path.write_text("1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0.2 0 0 1\n")  # same position, 23 deg apart
    with pytest.raises(DataError, match="lines 1 and 2"):
        read_trajectory(path, "tum")


def test_exact_duplicate_lines_are_dropped_with_a_warning(tmp_path):
    path = tmp_path / "dup.txt"
    path.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n3.0 2 0 0 0 0 0 1\n")
    with pytest.warns(UserWarning, match=f"{path}: dropped 1 line.*line 3 repeats line 2 \\(the same pose\\)"):
        poses, stamps = read_trajectory(path, "tum")
    np.testing.assert_array_equal(stamps, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(poses[:, 0, 3], [0.0, 1.0, 2.0])


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary file"),
        ("1.0 0 0 0 0 0 0 1 # caf\u00e9\n".encode("latin-1"), "not UTF-8"),
        (b"1" * 70000, "longer than"),
    ],
)
@pytest.mark.parametrize("fmt", ["kitti", "tum"])
def test_files_that_are_not_text_are_one_clear_error(tmp_path, content, pattern, fmt):
    path = tmp_path / "traj.txt"
    path.write_bytes(content)
    for read in (lambda: read_trajectory(path, fmt), lambda: detect_format(path)):
        with pytest.raises(DataError, match=pattern) as info:
            read()
        assert str(info.value).startswith(f"{path}:1:")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_an_endless_line_is_refused_quickly():
    start = time.perf_counter()
    with pytest.raises(DataError, match="/dev/zero:1:"):
        read_trajectory("/dev/zero", "kitti")
    assert time.perf_counter() - start < 2.0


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
    with pytest.warns(UserWarning, match="repeats"):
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


def _evo_pairs(a, b, max_diff, offset):
    """The poses evo's associate_trajectories keeps, as (stamp of a, stamp of b) in its order."""
    traj_a = PoseTrajectory3D(poses_se3=[np.eye(4)] * len(a), timestamps=np.array(a, dtype=np.float64))
    traj_b = PoseTrajectory3D(poses_se3=[np.eye(4)] * len(b), timestamps=np.array(b, dtype=np.float64))
    synced_a, synced_b = sync.associate_trajectories(traj_a, traj_b, max_diff=max_diff, offset_2=offset)
    return list(zip(synced_a.timestamps.tolist(), synced_b.timestamps.tolist()))


def test_associate_evo_is_evos_associate_trajectories_on_fr2_desk(shared_data):
    folder = shared_data / "trajectories"
    ref = file_interface.read_tum_trajectory_file(str(folder / "fr2_desk_groundtruth.txt"))
    est = file_interface.read_tum_trajectory_file(str(folder / "fr2_desk_ORB_kf_mono.txt"))
    ref_sync, est_sync = sync.associate_trajectories(ref, est)  # evo's default tolerance, 0.01 s
    with pytest.warns(UserWarning, match="repeats"):
        gt, gt_stamps = read_trajectory(folder / "fr2_desk_groundtruth.txt", "tum")
    poses, stamps = read_trajectory(folder / "fr2_desk_ORB_kf_mono.txt", "tum")
    idx_gt, idx_est = associate(gt_stamps, stamps, method="evo")
    assert idx_gt.size == ref_sync.num_poses == 118
    np.testing.assert_array_equal(gt_stamps[idx_gt], ref_sync.timestamps)
    np.testing.assert_array_equal(stamps[idx_est], est_sync.timestamps)
    np.testing.assert_allclose(gt[idx_gt], np.array(ref_sync.poses_se3), atol=1e-12)
    np.testing.assert_allclose(poses[idx_est], np.array(est_sync.poses_se3), atol=1e-12)
    # The TUM rule at its own default tolerance (0.02 s) gives 122 pairs on the same files.
    assert associate(gt_stamps, stamps)[0].size == 122
    assert associate(gt_stamps, stamps, 0.01)[0].size == 118


@given(
    a=st.lists(st.floats(0, 10, allow_nan=False), min_size=1, max_size=25, unique=True).map(sorted),
    b=st.lists(st.floats(0, 10, allow_nan=False), min_size=1, max_size=25, unique=True).map(sorted),
    max_diff=st.floats(0.01, 1.0),
    offset=st.floats(-0.5, 0.5),
)
def test_associate_evo_matches_evo_on_any_stamps(a, b, max_diff, offset):
    a_arr, b_arr = np.array(a), np.array(b)
    try:
        expected = _evo_pairs(a, b, max_diff, offset)
    except sync.SyncException:  # evo refuses to find nothing; ltmvo returns no pairs
        expected = []
    idx_a, idx_b = associate(a_arr, b_arr, max_diff, offset, method="evo")
    assert list(zip(a_arr[idx_a].tolist(), b_arr[idx_b].tolist())) == expected


def test_associate_is_one_to_one_where_nearest_neighbour_is_not():
    # Both estimate stamps are within max_diff of gt stamp 1.0 only. TUM's matching is one-to-one:
    # the closer one gets it and the other stays unmatched; evo's nearest neighbour uses 1.0 twice.
    gt, est = np.array([1.0, 1.05]), np.array([1.001, 1.004])
    idx_a, idx_b = associate(gt, est, max_diff=0.02)
    assert idx_a.tolist() == [0] and idx_b.tolist() == [0]
    evo_est, evo_gt = sync.matching_time_indices(est, gt, max_diff=0.02)
    assert evo_gt == [0, 0] and evo_est == [0, 1]
    assert associate(gt, est, max_diff=0.02, method="evo")[0].tolist() == [0, 0]
    with pytest.raises(ValueError, match="max_diff"):
        associate(gt, est, max_diff=0.0)
    with pytest.raises(ValueError, match="method"):
        associate(gt, est, method="nearest")
