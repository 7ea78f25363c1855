"""Metrics: ATE against evo, the KITTI devkit definition, snippet ATE, TUM ATE, and properties."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.tools import file_interface
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ltmvo.errors import DataError, ShapeError
from ltmvo.evaluation.metrics import (
    KITTI_LENGTHS,
    align_trajectory,
    ate,
    kitti_relative_errors,
    pool_kitti_errors,
    snippet_ate,
    tum_ate,
)
from ltmvo.evaluation.trajectory import chain, read_trajectory

# ---------------------------------------------------------------------------------------------
# helpers


def drive(seed: int, n: int, step: float = 1.0) -> np.ndarray:
    """A smooth, non-planar, non-collinear camera path ``[n, 4, 4]`` (about ``step`` m per frame)."""
    rng = np.random.default_rng(seed)
    rates = np.cumsum(rng.normal(scale=0.01, size=(n - 1, 3)), axis=0) + [0.0, 0.05, 0.0]
    T = np.tile(np.eye(4), (n - 1, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rates).as_matrix()
    T[:, :3, 3] = np.array([0.05, 0.02, -1.0]) * step + rng.normal(scale=0.05 * step, size=(n - 1, 3))
    return chain(T)


def random_rigid(seed: int, scale: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    G = np.eye(4)
    G[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    G[:3, 3] = rng.normal(scale=20.0, size=3)
    G[:3, :3] *= scale
    return G


def perturb(poses: np.ndarray, seed: int, trans: float, rot: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = poses.copy()
    out[:, :3, 3] += trans * rng.normal(size=(poses.shape[0], 3))
    out[:, :3, :3] = Rotation.from_rotvec(rot * rng.normal(size=(poses.shape[0], 3))).as_matrix() @ poses[:, :3, :3]
    return out


def transform(poses: np.ndarray, G: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Left-multiply a rigid ``G`` and scale the positions (rotations stay orthonormal)."""
    out = G @ poses
    out[:, :3, 3] *= scale
    return out


def devkit_reference(gt, est, lengths, step=10, float32=False):
    """evaluate_odometry.cpp's calcSequenceErrors + saveStats, one loop at a time."""
    f = np.float32 if float32 else float
    dist = [f(0.0)]
    for i in range(1, len(gt)):
        d = [f(gt[i - 1][k, 3]) - f(gt[i][k, 3]) for k in range(3)]
        dist.append(f(dist[-1] + f(math.sqrt(f(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])))))
    t_sum, r_sum, count = f(0.0), f(0.0), 0
    for first in range(0, len(gt), step):
        for length in lengths:
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > f(dist[first] + f(length)):
                    last = i
                    break
            if last == -1:
                continue
            dG = np.linalg.inv(gt[first]) @ gt[last]
            dP = np.linalg.inv(est[first]) @ est[last]
            E = np.linalg.inv(dP) @ dG
            a, b, c = f(E[0, 0]), f(E[1, 1]), f(E[2, 2])
            cos = f(0.5 * (float(f(f(a + b) + c)) - 1.0))
            r_err = f(math.acos(max(min(cos, f(1.0)), f(-1.0))))
            t = [f(E[k, 3]) for k in range(3)]
            t_err = f(math.sqrt(f(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])))
            t_sum = f(t_sum + f(t_err / f(length)))
            r_sum = f(r_sum + f(r_err / f(length)))
            count += 1
    return float(t_sum / f(count)), float(r_sum / f(count)), count


@pytest.fixture(scope="module")
def kitti00(shared_data):
    folder = shared_data / "trajectories"
    gt, _ = read_trajectory(folder / "KITTI_00_gt.txt")
    est, _ = read_trajectory(folder / "KITTI_00_ORB.txt")
    return folder, gt, est


# ---------------------------------------------------------------------------------------------
# ATE against evo


@pytest.mark.parametrize(
    ("align", "evo_kwargs"),
    [
        ("sim3", {"correct_scale": True}),
        ("se3", {"correct_scale": False}),
        ("scale", {"correct_only_scale": True}),
        ("none", None),
    ],
)
def test_ate_on_kitti00_equals_evo_ape(kitti00, align, evo_kwargs):
    folder, gt, est = kitti00
    ref = file_interface.read_kitti_poses_file(str(folder / "KITTI_00_gt.txt"))
    evo_est = file_interface.read_kitti_poses_file(str(folder / "KITTI_00_ORB.txt"))
    if evo_kwargs is not None:
        evo_est.align(ref, **evo_kwargs)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, evo_est))
    expected = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    assert ate(gt, est, align=align) == pytest.approx(expected, rel=1e-9)
    if align == "sim3":
        assert 0.5 < expected < 2.0  # ORB-SLAM2 on 00: about a metre over 3.7 km


def test_align_trajectory_keeps_rotations_orthonormal_and_scales_translations(kitti00):
    _, gt, est = kitti00
    aligned, alignment = align_trajectory(gt, est, align="sim3")
    assert alignment.scale != pytest.approx(1.0, abs=1e-3)
    rot = aligned[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(rot, 1, 2) @ rot, np.tile(np.eye(3), (len(gt), 1, 1)), atol=1e-6)
    np.testing.assert_allclose(
        aligned[:, :3, 3], alignment.scale * est[:, :3, 3] @ alignment.rotation.T + alignment.translation
    )


# ---------------------------------------------------------------------------------------------
# KITTI relative errors against a plain implementation of the devkit


@pytest.fixture(scope="module")
def kitti00_reference(kitti00):
    _, gt, est = kitti00
    est_sim3, _ = align_trajectory(gt, est, align="sim3")
    return {
        ("none", False): devkit_reference(list(gt), list(est), KITTI_LENGTHS),
        ("sim3", False): devkit_reference(list(gt), list(est_sim3), KITTI_LENGTHS),
        ("none", True): devkit_reference(list(gt), list(est), KITTI_LENGTHS, float32=True),
    }


@pytest.mark.parametrize(("align", "float32"), [("none", False), ("sim3", False), ("none", True)])
def test_kitti_errors_on_kitti00_equal_the_devkit_definition(kitti00, kitti00_reference, align, float32):
    _, gt, est = kitti00
    t_ref, r_ref, count = kitti00_reference[(align, float32)]
    result = kitti_relative_errors(gt, est, align=align, devkit_float32=float32)
    assert result.num_segments == count
    assert sum(e.num_segments for e in result.per_length.values()) == count
    assert result.translation_percent == pytest.approx(100 * t_ref, rel=1e-6 if float32 else 1e-10)
    assert result.rotation_deg_per_m == pytest.approx(math.degrees(r_ref), rel=1e-6 if float32 else 1e-10)


def test_kitti_errors_on_kitti00_plausible_and_modes_agree(kitti00):
    _, gt, est = kitti00
    plain = kitti_relative_errors(gt, est)
    devkit = kitti_relative_errors(gt, est, devkit_float32=True)
    assert 0.3 < plain.translation_percent < 1.5  # ORB-SLAM2 on 00 is well below 1 %
    assert plain.translation_percent == pytest.approx(devkit.translation_percent, rel=1e-4)
    assert plain.rotation_deg_per_m == pytest.approx(devkit.rotation_deg_per_m, rel=1e-3)
    assert kitti_relative_errors(gt, est, align="se3").translation_percent == pytest.approx(plain.translation_percent)
    # The pooled mean is over segments, not a mean of the per-length means.
    weights = np.array([e.num_segments for e in plain.per_length.values()], dtype=float)
    per_length_t = np.array([e.translation_percent for e in plain.per_length.values()])
    assert plain.translation_percent == pytest.approx(np.sum(weights * per_length_t) / weights.sum())
    assert plain.translation_percent != pytest.approx(per_length_t.mean(), rel=1e-3)
    assert plain.segments.shape == (plain.num_segments, 5)
    assert np.all(plain.segments[:, 0] % 10 == 0)


def test_kitti_errors_short_path_gives_nan_not_an_error(shared_data):
    gt, _ = read_trajectory(shared_data / "kitti_odometry" / "poses" / "06.txt")
    gt = gt[:51]  # the 60 m clip beside the images
    est = perturb(gt, 0, trans=0.05, rot=0.001)
    full = kitti_relative_errors(gt, est)
    assert full.num_segments == 0
    assert math.isnan(full.translation_percent) and math.isnan(full.rotation_deg_per_m)
    assert all(e.num_segments == 0 and math.isnan(e.translation_percent) for e in full.per_length.values())
    short = kitti_relative_errors(gt, est, lengths=(10, 20, 30, 40, 50))
    assert short.num_segments > 0 and short.lengths == (10, 20, 30, 40, 50)
    assert 0 < short.translation_percent < 5
    t_ref, r_ref, count = devkit_reference(list(gt), list(est), (10, 20, 30, 40, 50))
    assert short.num_segments == count
    assert short.translation_percent == pytest.approx(100 * t_ref)


def test_kitti_errors_segment_end_is_strictly_beyond_the_length():
    # Straight line, exactly 1 m per frame: a 5 m segment from frame 0 ends at frame 6 (d = 6 > 5),
    # not at frame 5 (d = 5 is not > 5).
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, 2, 3] = -1.0
    gt = chain(T)
    result = kitti_relative_errors(gt, gt, lengths=(5,), step=1)
    assert result.segments[0, :3].tolist() == [0, 6, 5]
    assert result.num_segments == 5  # starts 0..4; start 5 would need frame 11


def test_pool_kitti_errors(kitti00):
    _, gt, est = kitti00
    a = kitti_relative_errors(gt[:2000], est[:2000])
    b = kitti_relative_errors(gt[2000:], est[2000:])
    pooled = pool_kitti_errors([a, b])
    assert pooled.num_segments == a.num_segments + b.num_segments
    expected = (a.translation_percent * a.num_segments + b.translation_percent * b.num_segments) / pooled.num_segments
    assert pooled.translation_percent == pytest.approx(expected)
    with pytest.raises(ValueError, match="different segment lengths"):
        pool_kitti_errors([a, kitti_relative_errors(gt[:500], est[:500], lengths=(50,))])


# ---------------------------------------------------------------------------------------------
# snippet ATE


def _perpendicular_walk(n: int) -> tuple[np.ndarray, np.ndarray]:
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n)  # 1 m per frame along z
    est = np.tile(np.eye(4), (n, 1, 1))
    est[:, 0, 3] = np.arange(n)  # 1 m per frame along x: least-squares scale 0
    return gt, est


def test_snippet_ate_by_hand():
    gt, est = _perpendicular_walk(12)
    mean, std = snippet_ate(gt, est, n=5)
    assert mean == pytest.approx(math.sqrt(0 + 1 + 4 + 9 + 16) / 5)  # ||g||_F / n with g = 0..4 m
    assert std == pytest.approx(0.0, abs=1e-12)
    # Monodepth2's evaluate_pose.py also scores the shorter snippets at the end (4, 3 and 2 frames).
    mean_md2, _ = snippet_ate(gt, est, n=5, chaining="monodepth2")
    tails = [math.sqrt(14) / 4, math.sqrt(5) / 3, 1 / 2]
    assert mean_md2 == pytest.approx((8 * math.sqrt(30) / 5 + sum(tails)) / 11)


def test_snippet_ate_is_scale_free_per_snippet():
    gt = drive(3, 40)
    est = gt.copy()
    est[:, :3, 3] *= 0.37
    assert snippet_ate(gt, est)[0] == pytest.approx(0.0, abs=1e-12)
    assert snippet_ate(gt, est, chaining="monodepth2")[0] == pytest.approx(0.0, abs=1e-12)


def test_snippet_ate_needs_n_poses():
    gt = drive(0, 4)
    with pytest.raises(ShapeError, match="n=5"):
        snippet_ate(gt, gt, n=5)
    with pytest.raises(ValueError, match="chaining"):
        snippet_ate(gt, gt, n=3, chaining="sfmlearner")


# ---------------------------------------------------------------------------------------------
# TUM


@pytest.mark.parametrize(("align", "correct_scale"), [("sim3", True), ("se3", False)])
def test_tum_ate_fr2_desk_equals_evo(shared_data, align, correct_scale):
    folder = shared_data / "trajectories"
    with pytest.warns(UserWarning, match="repeats"):  # one instant sampled twice, read once
        gt, gt_stamps = read_trajectory(folder / "fr2_desk_groundtruth.txt", "tum")
    est, est_stamps = read_trajectory(folder / "fr2_desk_ORB_kf_mono.txt", "tum")
    ref = file_interface.read_tum_trajectory_file(str(folder / "fr2_desk_groundtruth.txt"))
    traj = file_interface.read_tum_trajectory_file(str(folder / "fr2_desk_ORB_kf_mono.txt"))
    ref_sync, traj_sync = sync.associate_trajectories(ref, traj, max_diff=0.02)
    traj_sync = copy.deepcopy(traj_sync)
    traj_sync.align(ref_sync, correct_scale=correct_scale)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref_sync, traj_sync))
    expected = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    assert tum_ate(gt_stamps, gt, est_stamps, est, max_diff=0.02, align=align) == pytest.approx(expected, rel=1e-9)


def test_tum_ate_without_matches_is_an_error():
    gt = drive(1, 10)
    with pytest.raises(DataError, match="matched"):
        tum_ate(np.arange(10.0), gt, np.arange(10.0) + 100.0, gt)
    with pytest.raises(ShapeError, match="est_stamps"):
        tum_ate(np.arange(10.0), gt, np.arange(9.0), gt)


# ---------------------------------------------------------------------------------------------
# input validation


def test_metrics_reject_bad_input():
    gt = drive(0, 30)
    with pytest.raises(ShapeError, match="same number of poses.*30 and 29"):
        ate(gt, gt[:-1])
    with pytest.raises(ShapeError, match="same number of poses"):
        kitti_relative_errors(gt, gt[:-1])
    bad = gt.copy()
    bad[4, 1, 3] = np.nan
    with pytest.raises(DataError, match="est: pose 4"):
        ate(gt, bad)
    with pytest.raises(DataError, match="gt: pose 4"):
        snippet_ate(bad, gt)
    scaled = gt.copy()
    scaled[:, :3, :3] *= 2.0  # a Sim(3) block
    with pytest.raises(DataError, match="not rigid"):
        kitti_relative_errors(gt, scaled)
    with pytest.raises(ValueError, match="align"):
        ate(gt, gt, align="umeyama")
    with pytest.raises(ValueError, match="lengths"):
        kitti_relative_errors(gt, gt, lengths=(0, 10))
    with pytest.raises(ValueError, match="step"):
        kitti_relative_errors(gt, gt, step=0)
    still = np.tile(np.eye(4), (30, 1, 1))
    with pytest.raises(DataError, match="cannot align"):
        ate(gt, still)


# ---------------------------------------------------------------------------------------------
# properties

SHORT_LENGTHS = (3, 6, 10)


def all_metrics(gt: np.ndarray, est: np.ndarray) -> dict[str, float]:
    stamps = np.arange(gt.shape[0]) * 0.1
    values = {f"ate_{a}": ate(gt, est, align=a) for a in ("sim3", "se3")}
    for a in ("none", "sim3"):
        rel = kitti_relative_errors(gt, est, align=a, lengths=SHORT_LENGTHS, step=2)
        values[f"t_rel_{a}"] = rel.translation_percent
        values[f"r_rel_{a}"] = rel.rotation_deg_per_m
    values["snippet"] = snippet_ate(gt, est)[0]
    values["tum"] = tum_ate(stamps, gt, stamps, est)
    return values


seeds = st.integers(0, 2**31 - 1)


@given(seed=seeds, n=st.integers(15, 40))
def test_every_metric_is_zero_for_a_perfect_estimate(seed, n):
    gt = drive(seed, n)
    for name, value in all_metrics(gt, gt).items():
        assert value == pytest.approx(0.0, abs=1e-5), name


@given(seed=seeds, n=st.integers(15, 40))
def test_metrics_are_invariant_to_a_rigid_transform_of_the_estimate(seed, n):
    gt = drive(seed, n)
    est = perturb(gt, seed, trans=0.1, rot=0.01)
    moved = transform(est, random_rigid(seed))
    before, after = all_metrics(gt, est), all_metrics(gt, moved)
    for name in before:
        assert after[name] == pytest.approx(before[name], rel=1e-6, abs=1e-9), name
    assert ate(gt, moved, align="none") != pytest.approx(ate(gt, est, align="none"), rel=1e-3)


@given(seed=seeds, n=st.integers(15, 40), scale=st.floats(0.05, 20.0))
def test_sim3_metrics_are_invariant_to_a_global_scale(seed, n, scale):
    gt = drive(seed, n)
    est = perturb(gt, seed, trans=0.1, rot=0.01)
    scaled = transform(est, random_rigid(seed), scale=scale)
    assert ate(gt, scaled) == pytest.approx(ate(gt, est), rel=1e-6)
    for a in ("sim3",):
        r0 = kitti_relative_errors(gt, est, align=a, lengths=SHORT_LENGTHS, step=2)
        r1 = kitti_relative_errors(gt, scaled, align=a, lengths=SHORT_LENGTHS, step=2)
        assert r1.translation_percent == pytest.approx(r0.translation_percent, rel=1e-6)
        assert r1.rotation_deg_per_m == pytest.approx(r0.rotation_deg_per_m, rel=1e-6)
    assert snippet_ate(gt, scaled)[0] == pytest.approx(snippet_ate(gt, est)[0], rel=1e-6)


@given(seed=seeds, n=st.integers(15, 40))
def test_metrics_grow_with_injected_noise(seed, n):
    gt = drive(seed, n)
    small = all_metrics(gt, perturb(gt, seed, trans=0.02, rot=0.002))
    large = all_metrics(gt, perturb(gt, seed, trans=0.2, rot=0.02))
    for name in small:
        assert 0 < small[name] < large[name], name
