"""FlowNet's multi-scale EPE: weights, area-downsampled targets divided by div_flow, sum per image."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from ltmvo.errors import ShapeError
from ltmvo.losses.flow import MULTISCALE_WEIGHTS, end_point_error, multiscale_epe


def predictions(batch: int, h: int, w: int, value: float = 0.0) -> list[torch.Tensor]:
    return [torch.full((batch, 2, h // 2**k, w // 2**k), value) for k in range(2, 7)]


def test_weights_are_flownets():
    assert MULTISCALE_WEIGHTS == (0.005, 0.01, 0.02, 0.08, 0.32)


@settings(max_examples=20, deadline=None)
@given(u=st.floats(-10, 10), v=st.floats(-10, 10), batch=st.integers(1, 3))
def test_constant_flow_against_zero_prediction(u, v, batch):
    # each scale: |target / 20| summed over its pixels, per image
    target = torch.tensor([u, v]).view(1, 2, 1, 1).expand(batch, 2, 64, 128)
    expected = sum(
        wt * (h * w) * (u * u + v * v) ** 0.5 / 20
        for wt, (h, w) in zip(MULTISCALE_WEIGHTS, [(16, 32), (8, 16), (4, 8), (2, 4), (1, 2)], strict=True)
    )
    assert float(multiscale_epe(predictions(batch, 64, 128), target)) == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_targets_are_area_averaged_not_rescaled():
    target = torch.zeros(1, 2, 64, 64)
    target[:, 0, :, 32:] = 20.0  # right half moves 20 px
    flows = predictions(1, 64, 64)
    flows[-1] = torch.tensor([[[[0.5]], [[0.0]]]])  # flow6 (1x1): the mean of the target / 20
    weights = (0, 0, 0, 0, 1)
    assert float(multiscale_epe(flows, target, weights=weights)) == pytest.approx(0.0, abs=1e-6)
    finest = F.interpolate(target / 20, (16, 16), mode="area")
    flows[0] = finest
    assert float(multiscale_epe(flows, target, weights=(1, 0, 0, 0, 0))) == pytest.approx(0.0, abs=1e-6)


def test_valid_mask_removes_pixels():
    target = torch.zeros(1, 2, 64, 64)
    target[:, :, :32] = 40.0  # a wrong top half, masked out
    valid = torch.zeros(1, 1, 64, 64, dtype=torch.bool)
    valid[:, :, 32:] = True
    assert float(multiscale_epe(predictions(1, 64, 64), target, valid=valid)) == pytest.approx(0.0, abs=1e-6)
    assert float(multiscale_epe(predictions(1, 64, 64), target)) > 1.0
    assert float(end_point_error(torch.zeros_like(target), target, valid)) == 0.0
    assert float(end_point_error(torch.zeros_like(target), target)) == pytest.approx(0.5 * 40 * 2**0.5)


def test_bad_shapes_are_named():
    target = torch.zeros(2, 2, 64, 64)
    with pytest.raises(ValueError, match="flows"):
        multiscale_epe(predictions(2, 64, 64)[:4], target)
    with pytest.raises(ShapeError, match=r"flows\[1\]"):
        multiscale_epe([p if k != 1 else p[:1] for k, p in enumerate(predictions(2, 64, 64))], target)
    with pytest.raises(ShapeError, match="target"):
        end_point_error(torch.zeros(2, 2, 8, 8), torch.zeros(2, 2, 8, 9))
