"""The one scoring of an estimated trajectory: the keys of every metrics output.

:func:`score_trajectory` is what ``metrics.json``, ``VOSequenceEnv``'s ``info["metrics"]``, the
streaming validation's logs and ``python -m ltmvo.evaluation --json`` hold, key for key:

=====================  ==========================================================================
``ate_m``              ATE RMSE (m, the ground truth's unit) after ``align`` (Sim(3) by default)
``t_rel_percent``      KITTI relative translation error (%), segments of ``lengths_m``, after ``align``
``r_rel_deg_per_m``    KITTI relative rotation error (deg/m; x100 for the deg/100 m of many papers)
``num_segments``       segments behind the two relative errors
``lengths_m``          the segment lengths (m) used; ``[]`` when relative errors were not asked for
``path_length_m``      length of the ground-truth path (m)
``num_poses``          poses scored (matched pairs for time-stamped trajectories)
``align``              the alignment: ``"sim3"``, ``"se3"``, ``"scale"`` or ``"none"``
``snippet_ate``        the 5-frame snippet ATE of SfMLearner / Monodepth2 (m), mean over snippets
``snippet_ate_std``    its standard deviation
``still_camera_ate_m`` the ATE of a camera that never leaves the true mean position: the score of
                       an estimate that knows nothing, which an ATE has to beat
``motion_correlation`` ``{"rotation", "translation"}``: correlation of the per-frame motion with the
                       truth's (:mod:`~ltmvo.evaluation.correlation`)
=====================  ==========================================================================

Relative-error lengths (``lengths="auto"``, the default): the KITTI benchmark's 100..800 m when the
ground-truth path is longer than 100 m, so that KITTI sequences get the devkit's own figures
(segments longer than the path simply do not exist, as in the devkit); on a shorter path, eight
lengths at 10 %, 20 %, .., 80 % of it (rounded to mm). Those are not KITTI figures: ``lengths_m``
records them and the results tables say so.

NaN policy (one for every output; JSON writes NaN as ``null`` and :func:`scores_from_json` reads
it back): a value is NaN where it is undefined, never an exception.

- No alignment exists (the estimated or true positions do not move, or are degenerate for the
  alignment): ``ate_m``, ``t_rel_percent`` and ``r_rel_deg_per_m`` are NaN (``num_segments`` 0).
- No segment of the lengths exists, or relative errors were not asked for (``lengths=None``, e.g.
  TUM keyframe trajectories): the two relative errors are NaN, ``num_segments`` is 0.
- Fewer than 5 poses: ``snippet_ate`` and ``snippet_ate_std`` are NaN; fewer than 3, or a motion
  that is constant: the ``motion_correlation`` entries are NaN.

``path_length_m``, ``num_poses`` and ``still_camera_ate_m`` are always finite. Malformed input
(different lengths, non-finite or non-rigid poses) is still an error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any, Literal

import numpy as np

from ltmvo.errors import DataError
from ltmvo.evaluation.correlation import motion_correlation
from ltmvo.evaluation.metrics import (
    KITTI_LENGTHS,
    Align,
    align_trajectory,
    ate,
    kitti_relative_errors,
    snippet_ate,
    trajectory_distances,
)
from ltmvo.evaluation.trajectory import check_poses

__all__ = [
    "SCORE_KEYS",
    "SNIPPET_FRAMES",
    "relative_error_lengths",
    "score_trajectory",
    "scores_from_json",
    "scores_to_json",
]

#: The keys of :func:`score_trajectory`, in the order of the module docstring.
SCORE_KEYS: tuple[str, ...] = (
    "ate_m",
    "t_rel_percent",
    "r_rel_deg_per_m",
    "num_segments",
    "lengths_m",
    "path_length_m",
    "num_poses",
    "align",
    "snippet_ate",
    "snippet_ate_std",
    "still_camera_ate_m",
    "motion_correlation",
)

#: Frames of a snippet of the snippet ATE (the literature's 5).
SNIPPET_FRAMES = 5

Lengths = Sequence[float] | Literal["auto"] | None


def relative_error_lengths(gt: Any) -> tuple[float, ...]:
    """The ``"auto"`` segment lengths (m) for a ground truth ``[N, 4, 4]`` (see the module docstring)."""
    path = float(trajectory_distances(gt)[-1])
    if path > KITTI_LENGTHS[0]:
        return tuple(float(v) for v in KITTI_LENGTHS)
    if path <= 0.0:
        return ()
    return tuple(round(path * k / 10.0, 3) for k in range(1, 9))


def _lengths(gt: np.ndarray, lengths: Lengths) -> tuple[float, ...]:
    if lengths is None:
        return ()
    if isinstance(lengths, str):
        if lengths != "auto":
            raise ValueError(f"lengths: expected 'auto', None or segment lengths in metres, got {lengths!r}")
        return relative_error_lengths(gt)
    return tuple(float(v) for v in lengths)


def score_trajectory(
    gt: Any, est: Any, *, align: Align = "sim3", lengths: Lengths = "auto", step: int = 10
) -> dict[str, Any]:
    """Score an estimate against its ground truth: a dict with the keys :data:`SCORE_KEYS`.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]`` (anything
            :func:`~ltmvo.evaluation.trajectory.check_poses` accepts).
        est: estimated poses ``[N, 4, 4]``, matched to ``gt`` by index (associate time-stamped
            trajectories first).
        align: alignment of the estimate for ATE and the relative errors (``"sim3"``: monocular).
        lengths: relative-error segment lengths in metres, ``"auto"`` (see the module docstring)
            or None to leave the relative errors out.
        step: frames between relative-error segment starts (the devkit's 10).

    Returns:
        Plain Python values: floats (NaN where undefined, see the module docstring), ints,
        ``lengths_m`` a list, ``align`` a str and ``motion_correlation`` a dict of two floats.
    """
    gt_arr = check_poses(gt, "gt")
    est_arr = check_poses(est, "est")
    used = _lengths(gt_arr, lengths)
    nan = math.nan
    scores: dict[str, Any] = {
        "ate_m": nan,
        "t_rel_percent": nan,
        "r_rel_deg_per_m": nan,
        "num_segments": 0,
        "lengths_m": list(used),
        "path_length_m": float(trajectory_distances(gt_arr)[-1]),
        "num_poses": int(gt_arr.shape[0]),
        "align": align,
        "snippet_ate": nan,
        "snippet_ate_std": nan,
        "still_camera_ate_m": _still_camera_ate(gt_arr),
        "motion_correlation": {"rotation": nan, "translation": nan},
    }
    try:
        aligned, _ = align_trajectory(gt_arr, est_arr, align=align)
    except DataError:  # no alignment exists: the positions do not move (or are degenerate)
        aligned = None
    if aligned is not None:
        scores["ate_m"] = ate(gt_arr, aligned, align="none")
        if used:
            relative = kitti_relative_errors(gt_arr, aligned, align="none", lengths=used, step=step)
            scores.update(
                t_rel_percent=relative.translation_percent,
                r_rel_deg_per_m=relative.rotation_deg_per_m,
                num_segments=int(relative.num_segments),
            )
    if gt_arr.shape[0] >= SNIPPET_FRAMES:
        mean, std = snippet_ate(gt_arr, est_arr, n=SNIPPET_FRAMES)
        scores.update(snippet_ate=mean, snippet_ate_std=std)
    if gt_arr.shape[0] >= 3:
        scores["motion_correlation"] = asdict(motion_correlation(gt_arr, est_arr))
    return scores


def _still_camera_ate(gt: np.ndarray) -> float:
    positions = gt[:, :3, 3]
    return float(np.sqrt(((positions - positions.mean(0)) ** 2).sum(1).mean()))


def scores_to_json(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON's null), through dicts and lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: scores_to_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [scores_to_json(v) for v in value]
    return value


def scores_from_json(value: Any) -> Any:
    """The inverse of :func:`scores_to_json` for scores: null back to NaN, except in ``lengths_m``."""
    if value is None:
        return math.nan
    if isinstance(value, Mapping):
        return {k: (v if k == "lengths_m" else scores_from_json(v)) for k, v in value.items()}
    if isinstance(value, list):
        return [scores_from_json(v) for v in value]
    return value
