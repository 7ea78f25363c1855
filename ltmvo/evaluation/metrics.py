"""Trajectory metrics of the paper: ATE after alignment, the KITTI relative errors, snippet ATE.

Every metric takes camera-to-world poses ``[N, 4, 4]`` (float64 numpy arrays, ``[N, 3, 4]`` or evo
trajectories are accepted too), ground truth first, estimate second, matched by index. Lengths
must agree, entries must be finite and rotation blocks rigid (see
:func:`ltmvo.evaluation.trajectory.check_poses`); time-stamped trajectories are matched first with
:func:`tum_ate` / :func:`ltmvo.evaluation.trajectory.associate`.

Alignment modes (``align``), all through evo's Umeyama implementation on the positions:

- ``"sim3"``: rotation, translation and scale (monocular estimates; the paper's ATE).
- ``"se3"``: rotation and translation.
- ``"scale"``: the Umeyama scale alone, applied to the estimate's translations (evo's
  ``correct_only_scale``).
- ``"none"``: the estimate as it is.

Where the estimated positions lie on one line (a constant forward motion, as a pose net that
collapsed to one motion or the blind straight line gives), evo's Umeyama refuses (its covariance
is rank 1). The least-squares similarity still exists and is found in closed form: the line is
mapped onto the least-squares line through the true positions, parametrised as the estimate's is.
The rotation about that line is then arbitrary; no score depends on it (ATE sees positions, the
relative errors are invariant to a global rigid motion).

The aligned estimate is [R_a R_i | s R_a t_i + t_a]: the scale goes to the translations and the
rotations stay orthonormal. (Applying the 4x4 matrix [sR_a | t_a] instead would cancel the scale
inside every relative pose.)
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from evo.core.geometry import GeometryException, umeyama_alignment
from scipy.spatial.transform import Rotation

from ltmvo.errors import DataError, ShapeError
from ltmvo.evaluation.trajectory import associate, check_poses
from ltmvo.geometry.se3_numpy import rigid_inverse

Align = Literal["none", "se3", "scale", "sim3"]
ALIGN_MODES: tuple[str, ...] = ("none", "se3", "scale", "sim3")

#: Segment lengths (m) of the KITTI odometry benchmark.
KITTI_LENGTHS: tuple[int, ...] = (100, 200, 300, 400, 500, 600, 700, 800)

__all__ = [
    "ALIGN_MODES",
    "KITTI_LENGTHS",
    "Align",
    "Alignment",
    "KittiErrors",
    "LengthErrors",
    "align_trajectory",
    "ate",
    "kitti_relative_errors",
    "pool_kitti_errors",
    "snippet_ate",
    "trajectory_distances",
    "tum_ate",
]


@dataclass(frozen=True)
class Alignment:
    """A similarity x -> s R x + t that maps estimate positions onto ground-truth positions.

    Attributes:
        rotation: R ``[3, 3]``.
        translation: t ``[3]`` (m, ground-truth frame).
        scale: s (1 unless the mode estimates it).
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    def apply(self, poses: Any) -> np.ndarray:
        """Aligned poses [R R_i | s R t_i + t] of camera-to-world ``poses`` ``[N, 4, 4]``."""
        arr = check_poses(poses, "poses")
        out = arr.copy()
        out[:, :3, :3] = self.rotation @ arr[:, :3, :3]
        out[:, :3, 3] = self.scale * arr[:, :3, 3] @ self.rotation.T + self.translation
        return out


def _check_pair(gt: Any, est: Any, min_poses: int = 1) -> tuple[np.ndarray, np.ndarray]:
    gt_arr = check_poses(gt, "gt")
    est_arr = check_poses(est, "est")
    if gt_arr.shape[0] != est_arr.shape[0]:
        raise ShapeError(
            f"gt and est must have the same number of poses (matched by index), got {gt_arr.shape[0]} and "
            f"{est_arr.shape[0]}; associate time-stamped trajectories first (tum_ate / associate)"
        )
    if gt_arr.shape[0] < min_poses:
        raise ShapeError(f"gt, est: need at least {min_poses} poses, got {gt_arr.shape[0]}")
    return gt_arr, est_arr


def _check_align(align: str) -> None:
    if align not in ALIGN_MODES:
        raise ValueError(f"align: expected one of {ALIGN_MODES}, got {align!r}")


def align_trajectory(gt: Any, est: Any, *, align: Align = "sim3") -> tuple[np.ndarray, Alignment]:
    """Align an estimate to the ground truth with evo's Umeyama (least squares on positions).

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched to ``gt`` by index.
        align: ``"sim3"``, ``"se3"``, ``"scale"`` or ``"none"`` (see the module docstring).

    Returns:
        ``(aligned, alignment)``: the aligned estimate float64 ``[N, 4, 4]`` and the similarity used.

    Raises:
        DataError: the positions are degenerate for the alignment (e.g. all equal, or collinear
            for a rotation), as evo reports.
    """
    _check_align(align)
    gt_arr, est_arr = _check_pair(gt, est, min_poses=2 if align != "none" else 1)
    if align == "none":
        alignment = Alignment(np.eye(3), np.zeros(3), 1.0)
    else:
        try:
            rot, trans, scale = umeyama_alignment(est_arr[:, :3, 3].T, gt_arr[:, :3, 3].T, align in ("sim3", "scale"))
        except GeometryException as exc:
            line = _align_collinear(gt_arr[:, :3, 3], est_arr[:, :3, 3], with_scale=align in ("sim3", "scale"))
            if line is None:
                raise DataError(f"cannot align est to gt ({align}): {exc}") from None
            rot, trans, scale = line
        if not np.isfinite(scale) or scale <= 0:
            raise DataError(f"cannot align est to gt ({align}): the estimated positions do not move")
        if align == "scale":
            alignment = Alignment(np.eye(3), np.zeros(3), float(scale))
        else:
            alignment = Alignment(rot, trans, float(scale))
    return alignment.apply(est_arr), alignment


def _align_collinear(
    gt: np.ndarray, est: np.ndarray, *, with_scale: bool
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The least-squares similarity of estimated positions ``[N, 3]`` on one line, or None.

    With e_i = c + u_i d (|d| = 1), s R e_i + t = a + u_i b for b = s R d: a and b are the linear
    least-squares fit of the true positions on u (|b| = 1 without scale, the same direction), R is
    the smallest rotation taking d to b / |b|. None where the estimate does not lie on a line, does
    not move, or the true positions do not vary along it.
    """
    centred = est - est.mean(0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    if singular[0] <= 1e-12 or singular[1] > 1e-9 * singular[0]:
        return None
    d = vt[0]
    u = centred @ d
    g = gt - gt.mean(0)
    b = (u @ g) / (u @ u)
    norm = float(np.linalg.norm(b))
    if norm <= 1e-12:
        return None
    rot = Rotation.align_vectors((b / norm)[None], d[None])[0].as_matrix()  # the smallest rotation, d -> b
    scale = norm if with_scale else 1.0
    trans = gt.mean(0) - scale * rot @ est.mean(0)
    return rot, trans, scale


def ate(gt: Any, est: Any, *, align: Align = "sim3") -> float:
    """Absolute trajectory error: RMSE (m) of the position differences after alignment.

    Equals evo's ``APE(PoseRelation.translation_part)`` RMSE after ``est.align(gt, correct_scale=...)``
    (``evo_ape ... -as`` for ``"sim3"``).

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched by index.
        align: ``"sim3"`` (default, the paper's), ``"se3"``, ``"scale"`` or ``"none"``.

    Returns:
        The RMSE in metres (in the ground truth's unit).
    """
    gt_arr, _ = _check_pair(gt, est)
    aligned, _ = align_trajectory(gt_arr, est, align=align)
    diff = aligned[:, :3, 3] - gt_arr[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))


def tum_ate(
    gt_stamps: Any,
    gt_poses: Any,
    est_stamps: Any,
    est_poses: Any,
    *,
    max_diff: float = 0.02,
    offset: float = 0.0,
    align: Align = "sim3",
) -> float:
    """ATE of time-stamped trajectories, as the TUM benchmark's ``evaluate_ate.py``.

    Poses are matched with :func:`~ltmvo.evaluation.trajectory.associate` (ground truth first,
    ``offset`` added to the estimate's stamps), then :func:`ate` is taken over the matched pairs.
    ``evaluate_ate.py`` itself aligns with SE(3); ``align="sim3"`` is the monocular variant (the
    estimated scale equals ORB-SLAM's ``evaluate_ate_scale.py``).

    Args:
        gt_stamps: ``[Ng]`` seconds.
        gt_poses: ``[Ng, 4, 4]`` camera-to-world.
        est_stamps: ``[Ne]`` seconds.
        est_poses: ``[Ne, 4, 4]`` camera-to-world.
        max_diff: largest accepted stamp difference (s).
        offset: added to ``est_stamps`` before matching (s).
        align: alignment mode, see :func:`ate`.

    Returns:
        The translational RMSE in metres.
    """
    gt_arr = check_poses(gt_poses, "gt_poses")
    est_arr = check_poses(est_poses, "est_poses")
    for stamps, arr, name in ((gt_stamps, gt_arr, "gt_stamps"), (est_stamps, est_arr, "est_stamps")):
        if np.shape(stamps) != (arr.shape[0],):
            raise ShapeError(
                f"{name}: expected shape [{arr.shape[0]}] (one stamp per pose), got {list(np.shape(stamps))}"
            )
    idx_gt, idx_est = associate(gt_stamps, est_stamps, max_diff=max_diff, offset=offset)
    if idx_gt.size < 3:
        raise DataError(
            f"only {idx_gt.size} poses matched within max_diff={max_diff} s (offset {offset} s); need at least 3"
        )
    return ate(gt_arr[idx_gt], est_arr[idx_est], align=align)


@dataclass(frozen=True)
class LengthErrors:
    """Mean KITTI relative errors of the segments of one length.

    Attributes:
        translation_percent: mean of |t_E| / length, in percent (NaN without segments).
        rotation_deg_per_m: mean of angle(R_E) / length, in degrees per metre (NaN without segments).
        num_segments: how many segments of this length exist.
    """

    translation_percent: float
    rotation_deg_per_m: float
    num_segments: int


@dataclass(frozen=True)
class KittiErrors:
    """The KITTI odometry relative errors of one trajectory (or several, pooled).

    Attributes:
        translation_percent: mean over all segments of all lengths of |t_E| / length, in percent.
            NaN when no segment exists (the path is shorter than every length).
        rotation_deg_per_m: the same mean of the rotation angle of E / length, in degrees per metre
            (the devkit stores rad/m; many learning papers print deg/100 m = 100 x this).
        per_length: length (m) -> :class:`LengthErrors`, in the order of ``lengths``.
        num_segments: number of segments pooled.
        lengths: the segment lengths used (m); ``KITTI_LENGTHS`` for benchmark figures.
        segments: ``[num_segments, 5]`` rows (first frame, last frame, length, t_err / length in m/m,
            r_err / length in rad/m), the devkit's per-segment values, in the devkit's order.
    """

    translation_percent: float
    rotation_deg_per_m: float
    per_length: Mapping[float, LengthErrors]
    num_segments: int
    lengths: tuple[float, ...]
    segments: np.ndarray = field(repr=False, compare=False)


def trajectory_distances(poses: Any, *, float32: bool = False) -> np.ndarray:
    """Cumulative path length along the positions of ``poses`` ``[N, 4, 4]``: ``[N]``, d_0 = 0.

    With ``float32=True`` the sum is accumulated in 32-bit floats as the KITTI devkit does.
    """
    arr = check_poses(poses, "poses")
    if float32:
        steps = np.diff(arr[:, :3, 3].astype(np.float32), axis=0)
        step_len = np.sqrt(np.sum(steps * steps, axis=1, dtype=np.float32))
        return np.concatenate([np.zeros(1, np.float32), np.cumsum(step_len, dtype=np.float32)])
    step_len = np.linalg.norm(np.diff(arr[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step_len)])


def _mean(values: np.ndarray, float32: bool) -> float:
    if values.size == 0:
        return float("nan")
    if float32:  # the devkit sums in a float, front to back, then divides by (float)count
        return float(np.cumsum(values.astype(np.float32), dtype=np.float32)[-1] / np.float32(values.size))
    return float(np.mean(values))


def _summarise(segments: np.ndarray, lengths: tuple[float, ...], float32: bool) -> KittiErrors:
    per_length = {}
    for length in lengths:
        rows = segments[segments[:, 2] == length]
        per_length[length] = LengthErrors(
            translation_percent=100.0 * _mean(rows[:, 3], float32),
            rotation_deg_per_m=float(np.degrees(_mean(rows[:, 4], float32))),
            num_segments=int(rows.shape[0]),
        )
    return KittiErrors(
        translation_percent=100.0 * _mean(segments[:, 3], float32),
        rotation_deg_per_m=float(np.degrees(_mean(segments[:, 4], float32))),
        per_length=MappingProxyType(per_length),
        num_segments=int(segments.shape[0]),
        lengths=lengths,
        segments=segments,
    )


def kitti_relative_errors(
    gt: Any,
    est: Any,
    *,
    align: Align = "none",
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
    devkit_float32: bool = False,
) -> KittiErrors:
    """The KITTI odometry benchmark's relative translation and rotation errors.

    As ``evaluate_odometry.cpp`` (``calcSequenceErrors``): a segment starts at every ``step``-th frame
    f; for each length L it ends at the first frame l with d_l > d_f + L (strict), d being the
    cumulative path length of the *ground truth* (so the estimate never changes which segments
    exist); segments without such a frame are skipped. With dG = G_f^{-1} G_l, dP = P_f^{-1} P_l and
    E = dP^{-1} dG, the segment's errors are |t_E| / L and arccos(clamp((tr R_E - 1) / 2, -1, 1)) / L.
    The result is the plain mean over all segments of all lengths (no per-length averaging first).
    evo's RPE selects and normalises segments differently; it is not this metric.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched by index.
        align: applied to the estimate first. Relative errors are invariant to a rigid transform of
            the estimate, so ``"se3"`` gives the numbers of ``"none"`` and ``"scale"`` those of
            ``"sim3"`` (only the scale matters); ``"sim3"`` is the usual choice for monocular estimates.
        lengths: segment lengths in metres. The default is the benchmark's; other lengths (e.g.
            10..50 m for a 60 m clip) give numbers that are *not* the KITTI figures, report them so.
        step: frames between segment starts (the devkit's 10, "every second" at 10 Hz).
        devkit_float32: round as the devkit does (32-bit path lengths, trace, per-segment errors and
            sums) to reproduce its output digit for digit; ``False`` computes in float64. On KITTI 00
            the two differ from the 5th significant digit on.

    Returns:
        :class:`KittiErrors`. When no segment exists (the ground-truth path is not longer than the
        shortest length) the means are NaN and ``num_segments`` is 0; this is not an error.
    """
    _check_align(align)
    gt_arr, est_arr = _check_pair(gt, est)
    lengths_t = tuple(lengths)
    if not lengths_t or not all(np.isfinite(v) and v > 0 for v in lengths_t):
        raise ValueError(f"lengths: expected positive segment lengths in metres, got {lengths_t!r}")
    if len(set(lengths_t)) != len(lengths_t):
        raise ValueError(f"lengths: duplicated length in {lengths_t!r}")
    if not (isinstance(step, (int, np.integer)) and step >= 1):
        raise ValueError(f"step: expected a positive integer number of frames, got {step!r}")
    if align != "none":
        est_arr, _ = align_trajectory(gt_arr, est_arr, align=align)

    n = gt_arr.shape[0]
    dist = trajectory_distances(gt_arr, float32=devkit_float32)
    firsts = np.arange(0, n, step)
    seg_first, seg_last, seg_len_idx = [], [], []
    for k, length in enumerate(lengths_t):
        if devkit_float32:
            threshold = dist[firsts] + np.float32(length)
        else:
            threshold = dist[firsts] + float(length)
        last = np.searchsorted(dist, threshold, side="right")  # first index with d > threshold
        ok = last < n
        seg_first.append(firsts[ok])
        seg_last.append(last[ok])
        seg_len_idx.append(np.full(int(ok.sum()), k))
    first = np.concatenate(seg_first)
    last = np.concatenate(seg_last)
    len_idx = np.concatenate(seg_len_idx)
    order = np.lexsort((len_idx, first))  # the devkit loops over start frames, then lengths
    first, last, len_idx = first[order], last[order], len_idx[order]
    seg_lengths = np.array(lengths_t, dtype=np.float64)[len_idx]

    # General 4x4 inverses, as the devkit's Matrix::inv.
    delta_gt = np.linalg.inv(gt_arr[first]) @ gt_arr[last]
    delta_est = np.linalg.inv(est_arr[first]) @ est_arr[last]
    err = np.linalg.inv(delta_est) @ delta_gt
    if devkit_float32:
        diag = err[:, [0, 1, 2], [0, 1, 2]].astype(np.float32)
        trace = (diag[:, 0] + diag[:, 1]) + diag[:, 2]
        cos = (0.5 * (trace.astype(np.float64) - 1.0)).astype(np.float32)
        r_err = np.arccos(np.clip(cos, np.float32(-1.0), np.float32(1.0)))
        t_vec = err[:, :3, 3].astype(np.float32)
        t_err = np.sqrt(t_vec[:, 0] * t_vec[:, 0] + t_vec[:, 1] * t_vec[:, 1] + t_vec[:, 2] * t_vec[:, 2])
        len32 = seg_lengths.astype(np.float32)
        t_rel = (t_err / len32).astype(np.float64)
        r_rel = (r_err / len32).astype(np.float64)
    else:
        trace = np.trace(err[:, :3, :3], axis1=1, axis2=2)
        r_rel = np.arccos(np.clip(0.5 * (trace - 1.0), -1.0, 1.0)) / seg_lengths
        t_rel = np.linalg.norm(err[:, :3, 3], axis=1) / seg_lengths
    segments = np.stack([first, last, seg_lengths, t_rel, r_rel], axis=1) if first.size else np.zeros((0, 5))
    return _summarise(segments, lengths_t, devkit_float32)


def pool_kitti_errors(results: Iterable[KittiErrors]) -> KittiErrors:
    """Pool the segments of several trajectories, as the benchmark pools its test sequences.

    All results must use the same ``lengths``. The pooled means are plain means over every segment
    (in float64), so a long sequence weighs more than a short one.
    """
    items = list(results)
    if not items:
        raise ValueError("results: nothing to pool")
    lengths = items[0].lengths
    if any(r.lengths != lengths for r in items):
        raise ValueError("results: cannot pool errors computed over different segment lengths")
    return _summarise(np.concatenate([r.segments for r in items], axis=0), lengths, False)


def snippet_ate(
    gt: Any, est: Any, n: int = 5, *, chaining: Literal["exact", "monodepth2"] = "exact"
) -> tuple[float, float]:
    """The n-frame snippet ATE of SfMLearner (Zhou et al. 2017) and Monodepth2, mean and std.

    For every snippet of ``n`` consecutive frames, both trajectories are expressed relative to the
    snippet's first frame, the estimate gets the least-squares scale s = sum(g . p) / sum(p . p) on the
    positions, and the snippet error is ||s p - g||_F / n. That is the literature's definition:
    the norm is divided by n, not sqrt(n), so it is RMSE / sqrt(n), not an RMSE; kept for
    comparability with published tables.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched by index.
        n: snippet length in frames (5 in the literature).
        chaining: ``"exact"`` uses the true snippet positions (P_i^{-1} P_{i+k}) over the N - n + 1
            full snippets. ``"monodepth2"`` reproduces ``evaluate_pose.py``: positions from
            C <- C T_{j->j+1} (not a camera path; ground truth and estimate alike) and a snippet
            starting at every frame but the last, so the final ones are shorter.

    Returns:
        ``(mean, std)`` over snippets, in metres (``np.std``, population).
    """
    gt_arr, est_arr = _check_pair(gt, est)
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise ValueError(f"n: expected an integer snippet length >= 2, got {n!r}")
    num = gt_arr.shape[0]
    if num < n:
        raise ShapeError(f"gt, est: need at least n={n} poses for a snippet, got {num}")
    if chaining == "exact":
        # every snippet at once: [S, n] frame indices, positions relative to each snippet's first frame
        count = num - n + 1
        windows = np.arange(count)[:, None] + np.arange(n)
        g = np.einsum("sij,skj->ski", rigid_inverse(gt_arr[:count])[:, :3], gt_arr[windows][..., 3])
        p = np.einsum("sij,skj->ski", rigid_inverse(est_arr[:count])[:, :3], est_arr[windows][..., 3])
        values = _snippet_errors(g, p)
    elif chaining == "monodepth2":
        # Monodepth2's local pose between i and i+1 is inv(inv(G_i) G_{i+1}) = T_{i->i+1}.
        local_gt = rigid_inverse(gt_arr[1:]) @ gt_arr[:-1]
        local_est = rigid_inverse(est_arr[1:]) @ est_arr[:-1]
        chained = (
            (_chain_monodepth2(local_gt[i : i + n - 1]), _chain_monodepth2(local_est[i : i + n - 1]))
            for i in range(num - 1)
        )
        values = np.concatenate([_snippet_errors(g[None], p[None]) for g, p in chained])
    else:
        raise ValueError(f"chaining: expected 'exact' or 'monodepth2', got {chaining!r}")
    return float(values.mean()), float(values.std())


def _snippet_errors(g: np.ndarray, p: np.ndarray) -> np.ndarray:
    """||s p - g||_F / n of snippets' positions ``[S, n, 3]``, s each one's least-squares scale."""
    p = p + (g[:, :1] - p[:, :1])  # SfMLearner's first-point offset (zero here, kept for the definition)
    denom = np.sum(p * p, axis=(1, 2))
    scale = np.divide(np.sum(g * p, axis=(1, 2)), denom, out=np.zeros_like(denom), where=denom > 0)
    return np.sqrt(np.sum((scale[:, None, None] * p - g) ** 2, axis=(1, 2))) / g.shape[1]


def _chain_monodepth2(local: np.ndarray) -> np.ndarray:
    """Monodepth2's ``dump_xyz``: C_0 = I, C_{k+1} = C_k T_k; the translations ``[K+1, 3]``."""
    current = np.eye(4)
    xyz = [current[:3, 3].copy()]
    for pose in local:
        current = current @ pose
        xyz.append(current[:3, 3].copy())
    return np.array(xyz)
