"""How well an estimate's metric scale matches the ground truth's, with no scale fitted.

A monocular estimate made metric (from a known camera height, say) is scored without the Sim(3)
alignment that hides its scale:

- ``path_length_ratio``: the estimate's path length over the ground truth's (1 is exact; the
  path length does not change under SE(3), so no alignment is needed);
- ``per_frame_scale_error``: the median over frames of | |t^_{t-1->t}| / |t_{t-1->t}| - 1 |, the
  per-frame translation norms against the truth's, over the frames where the truth moves at least
  ``min_motion_m``;
- ``ate_se3_m``: the ATE RMSE after a rigid (SE(3)) alignment, no scale.

Poses are camera-to-world ``[N, 4, 4]``; per-frame motions T_{t-1->t} = P_t^{-1} P_{t-1}.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ltmvo.errors import DataError, ShapeError
from ltmvo.evaluation.metrics import ate, trajectory_distances
from ltmvo.evaluation.trajectory import check_poses, relative_poses

__all__ = ["SCALE_KEYS", "scale_errors"]

#: The keys of :func:`scale_errors`.
SCALE_KEYS: tuple[str, ...] = ("path_length_ratio", "per_frame_scale_error", "ate_se3_m")


def scale_errors(gt: Any, est: Any, *, min_motion_m: float = 0.05) -> dict[str, float]:
    """Scale errors of ``est`` against ``gt`` (the keys :data:`SCALE_KEYS`; NaN where undefined).

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]`` in metres.
        est: the estimate ``[N, 4, 4]``, frame for frame, in the unit it claims (metres).
        min_motion_m: frames whose true translation is shorter are left out of the per-frame error.

    Example:
        >>> poses = np.tile(np.eye(4), (5, 1, 1)); poses[:, 2, 3] = np.arange(5.0)
        >>> half = poses.copy(); half[:, 2, 3] *= 0.5
        >>> {k: round(v, 3) for k, v in scale_errors(poses, half).items()}
        {'path_length_ratio': 0.5, 'per_frame_scale_error': 0.5, 'ate_se3_m': 0.707}
    """
    gt_arr, est_arr = check_poses(gt, "gt"), check_poses(est, "est")
    if gt_arr.shape != est_arr.shape:
        raise ShapeError(f"gt, est: expected the same number of poses, got {len(gt_arr)} and {len(est_arr)}")
    gt_length = float(trajectory_distances(gt_arr)[-1])
    ratio = float(trajectory_distances(est_arr)[-1]) / gt_length if gt_length > 0 else math.nan
    gt_steps = np.linalg.norm(relative_poses(gt_arr)[:, :3, 3], axis=1)
    est_steps = np.linalg.norm(relative_poses(est_arr)[:, :3, 3], axis=1)
    moving = gt_steps >= min_motion_m
    per_frame = float(np.median(np.abs(est_steps[moving] / gt_steps[moving] - 1.0))) if moving.any() else math.nan
    try:
        rigid = ate(gt_arr, est_arr, align="se3")
    except DataError:  # too few distinct positions for an alignment
        rigid = math.nan
    return {"path_length_ratio": ratio, "per_frame_scale_error": per_frame, "ate_se3_m": rigid}
