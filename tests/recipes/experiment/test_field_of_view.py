"""recipes.experiment.field_of_view: the input camera against the training camera."""

from __future__ import annotations

import numpy as np
import pytest

from envs.sources.synthetic import kitti_like_intrinsics
from recipes.experiment.field_of_view import field_of_view_deg, field_of_view_warning

SIZE = (64, 128)


def test_kittis_own_camera_at_the_working_size_is_the_training_camera():
    """KITTI odometry's P0 (1241 x 376) scaled to 64 x 128 keeps its field of view: no warning."""
    K = np.array([[718.856 * 128 / 1241, 0, 607.19 * 128 / 1241], [0, 718.856 * 64 / 376, 185.2 * 64 / 376], [0, 0, 1]])
    assert field_of_view_deg(K, SIZE) == pytest.approx((81.6, 29.4), abs=0.5)
    assert field_of_view_warning(K, SIZE, trained_on_synthetic=True) is None


@pytest.mark.parametrize("focal_factor", [0.5, 1.6])
def test_a_wider_or_narrower_lens_is_warned_about(focal_factor):
    K = kitti_like_intrinsics(*SIZE)
    K[0, 0] *= focal_factor
    K[1, 1] *= focal_factor
    warning = field_of_view_warning(K, SIZE, trained_on_synthetic=True)
    assert warning is not None and "--adapt" in warning and "82 x 29" in warning
    assert field_of_view_warning(K, SIZE, trained_on_synthetic=False) is None
