"""Blind estimates: what an answer that looks at no image scores, to put beside every learned one.

A target is evidence only where these fail it. Two come from the ground truth's own statistics and
nothing else:

- :func:`straight_line`: the camera moving along its first optical axis at constant speed. Under
  Sim(3) alignment the speed and the direction are fitted anyway, so it is the constant-motion
  answer a collapsed pose net gives; a driving path is mostly straight, so its ATE is low.
- :func:`constant_depth`: one depth everywhere in an image; with per-image median scaling it is the
  depth net that learned nothing but the scale.

The still camera (every pose at the true mean position) is ``still_camera_ate_m`` of
:func:`~ltmvo.evaluation.score_trajectory`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ltmvo.evaluation.metrics import trajectory_distances
from ltmvo.evaluation.trajectory import check_poses

__all__ = ["STRAIGHT_LINE", "constant_depth", "straight_line"]

#: the method name of :func:`straight_line` in metrics and results tables
STRAIGHT_LINE = "straight_line"


def straight_line(gt: Any) -> np.ndarray:
    """A straight line at the ground truth's mean speed along the first camera's optical axis.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.

    Returns:
        ``[N, 4, 4]`` float64 camera-to-world poses in the first camera's frame: P_0 = I, P_t
        translated by ``t * v`` along +z (the optical axis), the rotation constant, with ``v`` the
        ground-truth path length over ``N - 1`` steps.
    """
    gt = check_poses(gt, "gt")
    n = gt.shape[0]
    speed = float(trajectory_distances(gt)[-1]) / max(n - 1, 1)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = speed * np.arange(n)
    return poses


def constant_depth(gt_depths: list[np.ndarray]) -> list[np.ndarray]:
    """One depth per image, shaped like each ground truth (median scaling sets its value).

    Args:
        gt_depths: ``[H, W]`` ground-truth depth maps.

    Returns:
        ``[H, W]`` maps of ones, float32.
    """
    return [np.ones(np.shape(depth), np.float32) for depth in gt_depths]
