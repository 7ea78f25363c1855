"""Evaluation: trajectories, the paper's metrics, plots, results tables and a geometric baseline.

Trajectories are camera-to-world poses P_t as float64 numpy arrays ``[N, 4, 4]``; frame-to-frame
motions T_{t-1->t} map points of camera t-1 to camera t, and P_t = P_{t-1} T_{t-1->t}^{-1}
(:func:`chain`). Command line: ``python -m ltmvo.evaluation GT EST [EST ...]``.
One function scores a trajectory for every output (:func:`score_trajectory`, the keys of
``metrics.json``, the env's ``info["metrics"]``, the validation logs and the command line's JSON).
"""

from __future__ import annotations

import importlib
from typing import Any

# Every name is imported on first use: ``python -m ltmvo.evaluation --help`` loads neither numpy
# nor evo, and nothing here loads torch.
_LAZY = {
    "KITTI_LENGTHS": "ltmvo.evaluation.metrics",
    "Alignment": "ltmvo.evaluation.metrics",
    "KittiErrors": "ltmvo.evaluation.metrics",
    "LengthErrors": "ltmvo.evaluation.metrics",
    "align_trajectory": "ltmvo.evaluation.metrics",
    "ate": "ltmvo.evaluation.metrics",
    "kitti_relative_errors": "ltmvo.evaluation.metrics",
    "pool_kitti_errors": "ltmvo.evaluation.metrics",
    "snippet_ate": "ltmvo.evaluation.metrics",
    "trajectory_distances": "ltmvo.evaluation.metrics",
    "tum_ate": "ltmvo.evaluation.metrics",
    "MotionCorrelation": "ltmvo.evaluation.correlation",
    "motion_correlation": "ltmvo.evaluation.correlation",
    "ResultRow": "ltmvo.evaluation.results",
    "evaluate_trajectory": "ltmvo.evaluation.results",
    "read_results_json": "ltmvo.evaluation.results",
    "results_markdown": "ltmvo.evaluation.results",
    "write_results_json": "ltmvo.evaluation.results",
    "write_results_markdown": "ltmvo.evaluation.results",
    "SCORE_KEYS": "ltmvo.evaluation.scoring",
    "relative_error_lengths": "ltmvo.evaluation.scoring",
    "score_trajectory": "ltmvo.evaluation.scoring",
    "ape_statistics": "ltmvo.evaluation.evo_stats",
    "rpe_statistics": "ltmvo.evaluation.evo_stats",
    "associate": "ltmvo.evaluation.trajectory",
    "chain": "ltmvo.evaluation.trajectory",
    "check_poses": "ltmvo.evaluation.trajectory",
    "detect_format": "ltmvo.evaluation.trajectory",
    "from_evo": "ltmvo.evaluation.trajectory",
    "read_trajectory": "ltmvo.evaluation.trajectory",
    "relative_poses": "ltmvo.evaluation.trajectory",
    "to_evo": "ltmvo.evaluation.trajectory",
    "write_trajectory": "ltmvo.evaluation.trajectory",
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
    "SCORE_KEYS",
    "align_trajectory",
    "Alignment",
    "ape_statistics",
    "associate",
    "ate",
    "chain",
    "check_poses",
    "detect_format",
    "evaluate_trajectory",
    "from_evo",
    "geometric_vo",
    "GeometricVO",
    "GeometricVOConfig",
    "kitti_relative_errors",
    "KittiErrors",
    "LengthErrors",
    "motion_correlation",
    "MotionCorrelation",
    "plot_errors_per_length",
    "plot_trajectories",
    "pool_kitti_errors",
    "pose_from_correspondences",
    "read_results_json",
    "read_trajectory",
    "relative_error_lengths",
    "relative_poses",
    "ResultRow",
    "results_markdown",
    "rpe_statistics",
    "score_trajectory",
    "snippet_ate",
    "to_evo",
    "trajectory_distances",
    "tum_ate",
    "write_results_json",
    "write_results_markdown",
    "write_trajectory",
]
