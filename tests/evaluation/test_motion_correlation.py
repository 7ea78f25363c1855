"""motion_correlation: ~1 for an estimate that follows the per-frame motion (any scale), ~0 for one
that ignores it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ltmvo.errors import ShapeError
from ltmvo.evaluation import chain, motion_correlation


def _drive(seed: int, n: int = 200) -> np.ndarray:
    """Camera-to-world poses of a path with varying speed and turns."""
    rng = np.random.default_rng(seed)
    motions = np.tile(np.eye(4), (n - 1, 1, 1))
    yaw = np.convolve(rng.normal(0, 0.02, n - 1), np.ones(9) / 9, mode="same")
    motions[:, :3, :3] = Rotation.from_rotvec(np.outer(yaw, [0, 1, 0])).as_matrix()
    motions[:, 2, 3] = -np.abs(np.convolve(rng.normal(1, 0.5, n - 1), np.ones(9) / 9, mode="same"))
    return chain(motions)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.01, 100.0))
def test_the_truth_at_any_scale_and_in_any_world_frame_correlates_fully(seed, scale):
    gt = _drive(seed)
    est = gt.copy()
    est[:, :3, 3] *= scale
    world = np.eye(4)
    world[:3, :3] = Rotation.from_rotvec([0.3, -1.0, 0.2]).as_matrix()
    world[:3, 3] = [5.0, -2.0, 7.0]
    r = motion_correlation(gt, world @ est)
    assert r.rotation == pytest.approx(1.0, abs=1e-6) and r.translation == pytest.approx(1.0, abs=1e-6)


def test_a_constant_motion_estimate_is_uncorrelated_though_its_path_is_plausible():
    gt = _drive(0)
    constant = np.tile(np.eye(4), (len(gt) - 1, 1, 1))
    constant[:, :3, :3] = Rotation.from_rotvec([0, 0.004, 0]).as_matrix()
    constant[:, 2, 3] = -1.0
    r = motion_correlation(gt, chain(constant))
    assert math.isnan(r.rotation) and math.isnan(r.translation)
    # the same with a little noise (what a collapsed network outputs): near zero
    rng = np.random.default_rng(1)
    noisy = constant.copy()
    noisy[:, :3, :3] = Rotation.from_rotvec(
        np.c_[np.zeros(len(noisy)), 0.004 + rng.normal(0, 1e-4, len(noisy)), np.zeros(len(noisy))]
    ).as_matrix()
    noisy[:, 2, 3] += rng.normal(0, 1e-3, len(noisy))
    r = motion_correlation(gt, chain(noisy))
    assert abs(r.rotation) < 0.3 and abs(r.translation) < 0.3


def test_partial_tracking_lies_between():
    gt = _drive(2)
    rng = np.random.default_rng(3)
    motions = np.linalg.inv(gt[1:]) @ gt[:-1]
    motions[:, :3, 3] += rng.normal(0, 0.3, (len(motions), 3))
    r = motion_correlation(gt, chain(motions))
    assert 0.1 < r.translation < 0.95 and r.rotation == pytest.approx(1.0, abs=1e-6)


def test_mismatched_or_too_short_trajectories_are_errors():
    gt = _drive(0, 10)
    with pytest.raises(ShapeError, match="10 ground-truth poses"):
        motion_correlation(gt, gt[:9])
    with pytest.raises(ShapeError, match="at least 3"):
        motion_correlation(gt[:2], gt[:2])


def test_every_lazy_name_of_the_package_is_its_object_even_after_its_module_is_imported():
    import importlib

    import ltmvo.evaluation as evaluation

    lazy = evaluation._LAZY
    for module_name in lazy.values():
        importlib.import_module(module_name)  # importing a submodule sets it as a package attribute
    for name, module_name in lazy.items():
        assert getattr(evaluation, name) is getattr(importlib.import_module(module_name), name), name
