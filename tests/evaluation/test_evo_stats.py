"""The batched RPE and rotation angles equal evo's own, pair by pair."""

from __future__ import annotations

import numpy as np
import pytest
from evo.core import lie_algebra, metrics
from scipy.spatial.transform import Rotation

from ltmvo.errors import DataError
from ltmvo.evaluation.evo_stats import DELTA_UNITS, rotation_angles_deg, rpe_results
from ltmvo.evaluation.trajectory import to_evo


def _path(n: int, seed: int) -> np.ndarray:
    """A wandering camera path ``[n, 4, 4]``: random small rotations and forward steps."""
    rng = np.random.default_rng(seed)
    poses, current = [], np.eye(4)
    for _ in range(n):
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
        step[:3, 3] = [rng.normal(0, 0.1), rng.normal(0, 0.05), 1.0 + rng.normal(0, 0.2)]
        current = current @ step
        poses.append(current)
    return np.stack(poses)


def _evo(gt: np.ndarray, est: np.ndarray, relation, delta: float, unit: str) -> metrics.RPE:
    rpe = metrics.RPE(relation, delta=delta, delta_unit=DELTA_UNITS[unit], all_pairs=False)
    rpe.process_data((to_evo(gt), to_evo(est)))
    return rpe


@pytest.mark.parametrize(("delta", "unit"), [(1, "f"), (7, "f"), (4.0, "m")])
def test_rpe_equals_evos_pair_by_pair(delta, unit):
    gt, est = _path(200, 0), _path(200, 1)
    ours = rpe_results(gt, est, delta=delta, delta_unit=unit)
    relations = {"translation_m": metrics.PoseRelation.translation_part}
    relations["rotation_deg"] = metrics.PoseRelation.rotation_angle_deg
    for key, relation in relations.items():
        evo = _evo(gt, est, relation, delta, unit)
        np.testing.assert_allclose(ours[key].np_arrays["error_array"], evo.error, rtol=1e-9, atol=1e-12)
        assert ours[key].info["title"] == str(evo) and ours[key].info["label"] == evo.get_result().info["label"]
        for name, value in evo.get_all_statistics().items():
            assert ours[key].stats[name] == pytest.approx(value, rel=1e-9, abs=1e-12), (key, name)


def test_rotation_angles_are_evos_so3_log_angles():
    rotations = Rotation.from_rotvec(np.random.default_rng(2).normal(0, 1.0, (50, 3))).as_matrix()
    expected = [lie_algebra.so3_log_angle(r, degrees=True) for r in rotations]
    np.testing.assert_allclose(rotation_angles_deg(rotations), expected, rtol=1e-12, atol=1e-12)


def test_rpe_without_a_pair_names_the_delta():
    gt = _path(10, 0)
    with pytest.raises(DataError, match="RPE with delta 1000 m"):
        rpe_results(gt, gt, delta=1000.0, delta_unit="m")
