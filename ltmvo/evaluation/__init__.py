"""Evaluation: trajectories, the paper's metrics, plots, results tables and a geometric baseline.

Trajectories are camera-to-world poses P_t as float64 numpy arrays ``[N, 4, 4]``; frame-to-frame
motions T_{t-1->t} map points of camera t-1 to camera t, and P_t = P_{t-1} T_{t-1->t}^{-1}
(:func:`chain`). Command line: ``python -m ltmvo.evaluation GT EST [EST ...]``.

:mod:`~ltmvo.evaluation.plots` (matplotlib) and :mod:`~ltmvo.evaluation.geometric_baseline`
(OpenCV) are imported on first use of their names.
"""

from __future__ import annotations

import importlib
from typing import Any

from ltmvo.evaluation.metrics import (
    KITTI_LENGTHS,
    Alignment,
    KittiErrors,
    LengthErrors,
    align_trajectory,
    ate,
    kitti_relative_errors,
    pool_kitti_errors,
    snippet_ate,
    trajectory_distances,
    tum_ate,
)
from ltmvo.evaluation.motion_correlation import MotionCorrelation, motion_correlation
from ltmvo.evaluation.results import (
    ResultRow,
    evaluate_trajectory,
    read_results_json,
    results_markdown,
    write_results_json,
    write_results_markdown,
)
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

_LAZY = {
    "plot_trajectories": "ltmvo.evaluation.plots",
    "plot_errors_per_length": "ltmvo.evaluation.plots",
    "GeometricVO": "ltmvo.evaluation.geometric_baseline",
    "GeometricVOConfig": "ltmvo.evaluation.geometric_baseline",
    "geometric_vo": "ltmvo.evaluation.geometric_baseline",
    "pose_from_correspondences": "ltmvo.evaluation.geometric_baseline",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "KITTI_LENGTHS",
    "Alignment",
    "GeometricVO",
    "GeometricVOConfig",
    "KittiErrors",
    "LengthErrors",
    "MotionCorrelation",
    "ResultRow",
    "align_trajectory",
    "associate",
    "ate",
    "chain",
    "check_poses",
    "evaluate_trajectory",
    "from_evo",
    "geometric_vo",
    "kitti_relative_errors",
    "motion_correlation",
    "plot_errors_per_length",
    "plot_trajectories",
    "pool_kitti_errors",
    "pose_from_correspondences",
    "read_results_json",
    "read_trajectory",
    "relative_poses",
    "results_markdown",
    "snippet_ate",
    "to_evo",
    "trajectory_distances",
    "tum_ate",
    "write_results_json",
    "write_results_markdown",
    "write_trajectory",
]
