"""Depth metrics on hand-made arrays: perfect, known errors, median scaling, masks, crops, sets."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ltmvo.errors import DataError, LtmvoError, ShapeError
from ltmvo.evaluation.depth import (
    GARG_CROP,
    crop_mask,
    depth_metrics,
    evaluate_depth,
    resize_depth,
)

GT = np.array([[2.0, 4.0], [10.0, 20.0]])


def test_perfect_prediction_gives_zero_errors_and_unit_deltas() -> None:
    m = depth_metrics(GT, GT.copy())
    assert (m.abs_rel, m.sq_rel, m.rmse, m.rmse_log) == (0.0, 0.0, 0.0, 0.0)
    assert (m.a1, m.a2, m.a3) == (1.0, 1.0, 1.0)
    assert m.scale == 1.0
    assert m.n_pixels == 4


def test_uniform_scale_error_gives_hand_computed_values() -> None:
    # pred = 1.5 gt everywhere: |g - p| / g = 0.5, (g - p)^2 / g = 0.25 g, ratio 1.5 in (1.25, 1.25^2)
    m = depth_metrics(GT, 1.5 * GT, median_scaling=False)
    assert m.abs_rel == pytest.approx(0.5)
    assert m.sq_rel == pytest.approx(0.25 * (2 + 4 + 10 + 20) / 4)  # 2.25
    assert m.rmse == pytest.approx(0.5 * math.sqrt((4 + 16 + 100 + 400) / 4))  # 0.5 sqrt(130)
    assert m.rmse_log == pytest.approx(math.log(1.5))
    assert (m.a1, m.a2, m.a3) == (0.0, 1.0, 1.0)
    assert m.scale == 1.0


def test_mixed_errors_give_hand_computed_values() -> None:
    gt = np.array([[10.0, 10.0]])
    pred = np.array([[11.0, 20.0]])  # ratios 1.1 (inside every threshold) and 2 (outside all)
    m = depth_metrics(gt, pred, median_scaling=False)
    assert m.abs_rel == pytest.approx((0.1 + 1.0) / 2)
    assert m.sq_rel == pytest.approx((1 / 10 + 100 / 10) / 2)
    assert m.rmse == pytest.approx(math.sqrt((1 + 100) / 2))
    assert m.rmse_log == pytest.approx(math.sqrt((math.log(1.1) ** 2 + math.log(2) ** 2) / 2))
    assert (m.a1, m.a2, m.a3) == (0.5, 0.5, 0.5)


def test_median_scaling_undoes_a_global_scale_exactly() -> None:
    m = depth_metrics(GT, GT / 7.0)
    assert m.abs_rel == pytest.approx(0.0, abs=1e-12)
    assert m.a1 == 1.0
    assert m.scale == pytest.approx(7.0)


@given(
    gt=arrays(np.float64, (6, 7), elements=st.floats(0.5, 79.0)),
    noise=arrays(np.float64, (6, 7), elements=st.floats(0.7, 1.4)),
    factor=st.floats(1e-2, 1e2),
)
def test_median_scaled_metrics_ignore_the_prediction_scale(gt: np.ndarray, noise: np.ndarray, factor: float) -> None:
    pred = gt * noise
    # wide clamps, so that clamping (applied after scaling) cannot differ between the two
    ref = depth_metrics(gt, pred, min_depth=1e-6, max_depth=1e6)
    scaled = depth_metrics(gt, factor * pred, min_depth=1e-6, max_depth=1e6)
    for field in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"):
        assert getattr(scaled, field) == pytest.approx(getattr(ref, field), rel=1e-9, abs=1e-12)
    assert scaled.scale * factor == pytest.approx(ref.scale, rel=1e-9)


def test_fixed_scale_is_applied_and_excludes_median_scaling() -> None:
    m = depth_metrics(GT, GT / 5.4, median_scaling=False, scale=5.4)
    assert m.abs_rel == pytest.approx(0.0, abs=1e-12)
    assert m.scale == 5.4
    with pytest.raises(DataError, match="median_scaling"):
        depth_metrics(GT, GT, scale=5.4)
    with pytest.raises(DataError, match="scale"):
        depth_metrics(GT, GT, median_scaling=False, scale=-1.0)


def test_invalid_ground_truth_pixels_are_ignored() -> None:
    gt = np.array([[0.0, 10.0], [90.0, np.nan]])  # no return, valid, beyond 80 m, NaN
    pred = np.array([[123.0, 10.0], [1.0, 3.0]])
    m = depth_metrics(gt, pred, median_scaling=False)
    assert m.n_pixels == 1
    assert m.abs_rel == 0.0


def test_predictions_are_clamped_to_the_depth_range() -> None:
    gt = np.array([[40.0, 40.0]])
    pred = np.array([[1000.0, 0.0]])  # clamped to 80 and to 1e-3
    m = depth_metrics(gt, pred, median_scaling=False)
    assert m.abs_rel == pytest.approx(((80 - 40) / 40 + (40 - 1e-3) / 40) / 2)


def test_garg_crop_bounds_and_masking() -> None:
    h, w = 375, 1242
    mask = crop_mask((h, w), "garg")
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1) == (int(GARG_CROP[0] * h), int(GARG_CROP[1] * h)) == (153, 371)
    assert (cols.min(), cols.max() + 1) == (44, 1197)
    eigen = crop_mask((h, w), "eigen")
    rows, cols = np.nonzero(eigen)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (124, 342, 44, 1197)
    assert crop_mask((3, 4), None).all()
    # a prediction that is wrong only outside the Garg crop scores perfectly with the crop
    gt = np.full((h, w), 20.0)
    pred = gt.copy()
    pred[:153] = 3.0
    assert depth_metrics(gt, pred, median_scaling=False, crop="garg").abs_rel == 0.0
    assert depth_metrics(gt, pred, median_scaling=False).abs_rel > 0.3
    with pytest.raises(DataError, match="crop"):
        depth_metrics(gt, pred, crop="kitti")  # type: ignore[arg-type]


def test_bad_inputs_raise_clear_errors() -> None:
    with pytest.raises(ShapeError, match="pred"):
        depth_metrics(GT, np.ones((2, 3)))
    with pytest.raises(ShapeError, match="gt"):
        depth_metrics(np.ones(4), np.ones(4))
    with pytest.raises(DataError, match="no valid pixel"):
        depth_metrics(np.zeros((2, 2)), np.ones((2, 2)))
    with pytest.raises(DataError, match="NaN"):
        depth_metrics(GT, np.full((2, 2), np.nan))
    with pytest.raises(DataError, match="median"):
        depth_metrics(GT, -GT)
    with pytest.raises(DataError, match="min_depth"):
        depth_metrics(GT, GT, min_depth=10.0, max_depth=5.0)
    assert issubclass(DataError, LtmvoError)


def test_torch_tensors_are_accepted() -> None:
    pred = torch.tensor(GT * 2.0, requires_grad=True)
    m = depth_metrics(torch.tensor(GT), pred)
    assert m.abs_rel == pytest.approx(0.0, abs=1e-12)
    assert m.scale == pytest.approx(0.5)


def test_set_metrics_are_means_of_per_image_metrics_with_per_image_scales() -> None:
    small = np.array([[10.0]])
    big = np.full((10, 10), 10.0)
    wrong = big.copy()
    wrong[:5] = 15.0  # half the pixels 50 % off, no scaling: abs_rel 0.25, a1 0.5
    result = evaluate_depth([small, big], [small, wrong], median_scaling=False)
    # a pixel-pooled mean would weight the 100-pixel image 100:1
    assert result.mean.abs_rel == pytest.approx((0.0 + 0.25) / 2)
    assert result.mean.a1 == pytest.approx((1.0 + 0.5) / 2)
    assert result.mean.n_pixels == 101
    assert [m.abs_rel for m in result.per_image] == [0.0, pytest.approx(0.25)]

    scaled = evaluate_depth([GT, GT], [GT / 2, GT * 3])  # each image has its own scale
    assert scaled.mean.abs_rel == pytest.approx(0.0, abs=1e-12)
    assert [m.scale for m in scaled.per_image] == [pytest.approx(2.0), pytest.approx(1 / 3)]
    med = (2.0 + 1 / 3) / 2
    assert scaled.mean.scale == pytest.approx(med)
    assert scaled.scale_std == pytest.approx(np.std([2.0 / med, (1 / 3) / med]))
    assert scaled.as_dict()["n_images"] == 2
    assert set(scaled.as_dict()) >= {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "scale"}

    stacked = evaluate_depth(np.stack([GT, GT]), np.stack([GT, GT]))
    assert stacked.mean.a1 == 1.0


def test_set_errors_name_the_image() -> None:
    with pytest.raises(DataError, match="2 ground-truth maps but 1"):
        evaluate_depth([GT, GT], [GT])
    with pytest.raises(DataError, match="no images"):
        evaluate_depth([], [])
    with pytest.raises(DataError, match="image 1"):
        evaluate_depth([GT, np.zeros((2, 2))], [GT, GT])


def test_resize_depth_interpolates_inverse_depth() -> None:
    assert np.allclose(resize_depth(np.full((3, 4), 7.0), (6, 8)), 7.0)
    # OpenCV half-pixel centres: the middle of 3 output columns samples the midpoint of the 2 inputs
    out = resize_depth(np.array([[1.0, 4.0]]), (1, 3))
    assert out[0, 1] == pytest.approx(1 / ((1 / 1 + 1 / 4) / 2))  # 1.6, not the depth mean 2.5
    with pytest.raises(DataError, match="positive"):
        resize_depth(np.zeros((2, 2)), (4, 4))
