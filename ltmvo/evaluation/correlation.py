"""How well per-frame motion follows the ground truth: a check that a VO method responds to its input.

Trajectory-level errors can look fair for an estimate that ignores the images: on a driving path
a constant forward motion lands within a fraction of the path's extent. The Pearson correlation of
the per-frame rotation angles and of the per-frame translation norms with the ground truth's is
about 0 for such an estimate and near 1 for a method that tracks turns and speed. Both are
invariant to the monocular scale and need no alignment.

Poses are camera-to-world ``[N, 4, 4]``; per-frame motions T_{t-1->t} = P_t^{-1} P_{t-1}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ltmvo.errors import ShapeError
from ltmvo.evaluation.trajectory import relative_poses

__all__ = ["MotionCorrelation", "motion_correlation"]


@dataclass(frozen=True)
class MotionCorrelation:
    """Pearson correlations with the ground truth's per-frame motion (NaN where either is constant).

    Attributes:
        rotation: of the rotation angles |log R_{t-1->t}|.
        translation: of the translation norms |t_{t-1->t}|.
    """

    rotation: float
    translation: float


def _angles(motions: np.ndarray) -> np.ndarray:
    cos = (np.trace(motions[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def _constant(x: np.ndarray) -> bool:
    # relative: a series that varies only by rounding (a chained constant motion) counts as constant
    return bool(x.std() <= 1e-9 * max(np.abs(x).max(), 1e-300))


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    if _constant(a) or _constant(b):
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def motion_correlation(gt: Any, estimate: Any) -> MotionCorrelation:
    """Correlate the per-frame motion of ``estimate`` with that of ``gt``.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        estimate: estimated poses ``[N, 4, 4]``, frame for frame (any scale and world frame).

    Returns:
        :class:`MotionCorrelation`.

    Raises:
        ShapeError: the trajectories differ in length or have fewer than 3 poses.

    Example:
        >>> from scipy.spatial.transform import Rotation
        >>> P = np.tile(np.eye(4), (20, 1, 1))
        >>> yaw = np.cumsum(np.linspace(0.0, 0.1, 20))  # turning ever faster
        >>> P[:, :3, :3] = Rotation.from_rotvec(np.outer(yaw, [0.0, 1.0, 0.0])).as_matrix()
        >>> P[:, 2, 3] = np.cumsum(np.linspace(1, 2, 20))
        >>> Q = P.copy(); Q[:, :3, 3] *= 3.0  # another scale: same correlations
        >>> r = motion_correlation(P, Q); round(r.rotation, 6), round(r.translation, 6)
        (1.0, 1.0)
    """
    gt_motion, est_motion = relative_poses(gt), relative_poses(estimate)
    if len(gt_motion) != len(est_motion):
        raise ShapeError(f"estimate: {len(est_motion) + 1} poses for {len(gt_motion) + 1} ground-truth poses")
    if len(gt_motion) < 2:
        raise ShapeError(f"gt: need at least 3 poses to correlate motions, got {len(gt_motion) + 1}")
    return MotionCorrelation(
        rotation=_pearson(_angles(gt_motion), _angles(est_motion)),
        translation=_pearson(np.linalg.norm(gt_motion[:, :3, 3], axis=1), np.linalg.norm(est_motion[:, :3, 3], axis=1)),
    )
