"""APE and RPE statistics through evo, as ``evo_ape`` / ``evo_rpe`` print them, and evo result files.

Both take the ground truth and an estimate that is already aligned (the alignment of
:func:`~ltmvo.evaluation.metrics.align_trajectory` is evo's Umeyama, so ``--align sim3`` equals
``evo_ape -as``), matched by index, as camera-to-world poses ``[N, 4, 4]``.

The statistics are evo's ``get_all_statistics()``: rmse, mean, median, std, min, max and sse.
APE is the translation part (m). RPE is taken between poses ``delta`` frames or metres apart
(``delta_unit`` ``"f"`` or ``"m"``, evo's ``--delta`` and ``--delta_unit``), for the translation
part (m) and the rotation angle (deg); evo's RPE is not the KITTI devkit's relative error (it uses
other segments and no normalisation by length).

:func:`save_result` writes the zip file that ``evo_res`` reads (evo's ``save_res_file``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from evo.core import filters, metrics
from evo.core.result import Result
from evo.core.units import Unit
from evo.tools import file_interface

from ltmvo.errors import DataError
from ltmvo.evaluation.trajectory import check_poses, to_evo
from ltmvo.geometry.se3_numpy import rigid_inverse

__all__ = [
    "DELTA_UNITS",
    "ape_result",
    "ape_statistics",
    "rotation_angles_deg",
    "rpe_results",
    "rpe_statistics",
    "save_result",
    "statistics",
]

#: ``--delta-unit`` letters and evo's units.
DELTA_UNITS: dict[str, Unit] = {"f": Unit.frames, "m": Unit.meters}


def _pair(gt: Any, est: Any, stamps: Any) -> tuple[Any, Any]:
    return to_evo(gt, stamps, name="reference"), to_evo(est, stamps, name="estimate")


def ape_result(gt: Any, est: Any, *, stamps: Any = None, title: str = "APE w.r.t. translation part (m)") -> Result:
    """evo's APE result (translation part, m) of an aligned estimate, trajectories included.

    Args:
        gt: ground truth ``[N, 4, 4]``.
        est: the aligned estimate ``[N, 4, 4]``, matched by index.
        stamps: timestamps ``[N]`` (s) of the matched poses, or None; with them the result holds the
            time axis that ``evo_res`` plots against.
        title: the result's title.
    """
    ref, traj = _pair(gt, est, stamps)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    result = ape.get_result("reference", "estimate")
    result.info["title"] = title
    _add_trajectories(result, ref, traj, stamps)
    return result


def ape_statistics(gt: Any, est: Any) -> dict[str, float]:
    """rmse, mean, median, std, min, max, sse of the APE (translation part, m) of an aligned estimate."""
    return statistics(ape_result(gt, est).stats)


def rpe_results(gt: Any, est: Any, *, delta: float = 1.0, delta_unit: str = "f") -> dict[str, Result]:
    """evo's RPE results between poses ``delta`` frames (``"f"``) or metres (``"m"``) apart.

    Pairs are chosen as ``evo_rpe`` chooses them by default: consecutive (not all pairs), from the
    estimate's path for metres.

    Args:
        gt: ground truth ``[N, 4, 4]``.
        est: the aligned estimate ``[N, 4, 4]``, matched by index.
        delta: the distance between the poses of a pair.
        delta_unit: ``"f"`` (frames; ``delta`` a positive integer) or ``"m"`` (metres).

    Returns:
        ``{"translation_m": ..., "rotation_deg": ...}``: the results for the translation part (m)
        and for the rotation angle (deg).

    Raises:
        ValueError: a bad ``delta`` or ``delta_unit``.
        DataError: no pair of poses is ``delta`` apart (evo's message).
    """
    if delta_unit not in DELTA_UNITS:
        raise ValueError(f"delta_unit: expected one of {sorted(DELTA_UNITS)}, got {delta_unit!r}")
    if not (np.isfinite(delta) and delta > 0) or (delta_unit == "f" and float(delta) != int(delta)):
        raise ValueError(f"delta: expected a positive {'integer ' if delta_unit == 'f' else ''}distance, got {delta!r}")
    unit = DELTA_UNITS[delta_unit]
    gt_arr, est_arr = check_poses(gt, "gt"), check_poses(est, "est")
    if gt_arr.shape[0] != est_arr.shape[0]:
        raise DataError(f"RPE: trajectories must have the same number of poses, got {len(gt_arr)} and {len(est_arr)}")
    translation = metrics.RPE(metrics.PoseRelation.translation_part, delta=float(delta), delta_unit=unit)
    rotation = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=float(delta), delta_unit=unit)
    try:
        # the pairs as evo_rpe picks them (consecutive, along the estimate)
        pairs = metrics.id_pairs_from_delta(list(est_arr), translation.delta, unit, translation.rel_delta_tol)
    except (metrics.MetricsException, filters.FilterException) as error:
        raise DataError(f"RPE with delta {delta:g} {delta_unit}: {error}") from None
    # evo's error poses E_i = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) (its RPE.rpe_base), all pairs at once; then
    # the translation norms and the rotation angles (evo: pair by pair, 2.8 s on KITTI 00's 4540 pairs)
    first, second = (np.array(index) for index in zip(*pairs))
    ref_rel = rigid_inverse(gt_arr[first]) @ gt_arr[second]
    est_rel = rigid_inverse(est_arr[first]) @ est_arr[second]
    errors = rigid_inverse(ref_rel) @ est_rel
    for rpe in (translation, rotation):
        rpe.E, rpe.delta_ids = list(errors), [int(j) for j in second]
    translation.error = np.linalg.norm(errors[:, :3, 3], axis=1)
    rotation.error = rotation_angles_deg(errors[:, :3, :3])
    return {
        "translation_m": translation.get_result("reference", "estimate"),
        "rotation_deg": rotation.get_result("reference", "estimate"),
    }


def rotation_angles_deg(rotations: np.ndarray) -> np.ndarray:
    """The angles (deg, >= 0) of rotation matrices ``[M, 3, 3]``, as evo's ``so3_log_angle`` gives
    each (the norm of scipy's rotation vector), in one call."""
    from scipy.spatial.transform import Rotation

    return np.abs(np.rad2deg(Rotation.from_matrix(rotations).magnitude()))


def rpe_statistics(results: dict[str, Result], *, delta: float, delta_unit: str) -> dict[str, Any]:
    """``{"delta", "delta_unit", "translation_m": {...}, "rotation_deg": {...}}`` of :func:`rpe_results`."""
    stats: dict[str, Any] = {"delta": float(delta), "delta_unit": delta_unit}
    stats.update({key: statistics(result.stats) for key, result in results.items()})
    return stats


def save_result(path: str | os.PathLike, result: Result) -> Path:
    """Write ``result`` as the zip file ``evo_res`` reads; the folder is created. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    file_interface.save_res_file(str(path), result, confirm_overwrite=False)
    return path


def _add_trajectories(result: Result, ref: Any, traj: Any, stamps: Any) -> None:
    # What evo_ape adds with --save_results, so that evo_res can plot over time and distance.
    result.add_trajectory("reference", ref)
    result.add_trajectory("estimate", traj)
    if stamps is not None:
        times = np.asarray(stamps, dtype=np.float64)
        result.add_np_array("seconds_from_start", times - times[0])
        result.add_np_array("timestamps", times)
        result.add_np_array("distances_from_start", ref.distances)
        result.add_np_array("distances", traj.distances)


def statistics(stats: dict[str, Any]) -> dict[str, float]:
    """A result's ``stats`` (rmse, mean, median, std, min, max, sse) as plain floats."""
    return {name: float(value) for name, value in stats.items()}
