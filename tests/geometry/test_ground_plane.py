"""ltmvo.geometry.ground_plane: the road plane in a depth map, and the scale a camera height gives."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.sources.synthetic import SyntheticSource
from envs.sources.synthetic.path import CAMERA_HEIGHT
from ltmvo.geometry.ground_plane import GroundRegion, camera_height, fit_ground_plane, metric_scale

H, W = 64, 128


@pytest.fixture(scope="module")
def synthetic():
    """Frames of a synthetic drive (a flat road 1.65 m below the camera) and their exact depth."""
    source = SyntheticSource(seed=9, length=40, height=H, width=W)
    K = torch.as_tensor(source.K)
    return [torch.as_tensor(source.depth(i)) for i in range(0, 40, 5)], K


def _plane_depth(height_m: float, K: torch.Tensor, pitch_rad: float = 0.0) -> torch.Tensor:
    """The exact depth of an infinite flat road ``height_m`` below a camera pitched by ``pitch_rad``."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    rays = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)])
    normal = torch.tensor([0.0, math.cos(pitch_rad), math.sin(pitch_rad)], dtype=torch.float64)
    along = torch.einsum("c,chw->hw", normal, rays)
    return torch.where(along > 1e-6, height_m / along.clamp(min=1e-6), torch.tensor(0.0, dtype=torch.float64))


def test_the_synthetic_road_is_found_at_the_camera_height(synthetic):
    depths, K = synthetic
    heights = [camera_height(depth, K) for depth in depths]
    assert all(abs(h - CAMERA_HEIGHT) < 0.1 * CAMERA_HEIGHT for h in heights), heights


@settings(max_examples=15, deadline=None)
@given(unit=st.floats(0.005, 200.0))
def test_a_known_scale_is_recovered_from_synthetic_frames_within_5_percent(synthetic, unit):
    """Depth in an arbitrary unit (metres / ``unit``): the camera height gives ``unit`` back."""
    depths, K = synthetic
    heights = [camera_height(depth / unit, K) for depth in depths]
    assert metric_scale(heights, CAMERA_HEIGHT) == pytest.approx(unit, rel=0.05)


@pytest.mark.parametrize("pitch_deg", [-8.0, 0.0, 5.0])
def test_a_pitched_camera_keeps_its_height(pitch_deg):
    K = torch.tensor([[70.0, 0.0, 63.5], [0.0, 70.0, 31.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    fit = fit_ground_plane(_plane_depth(1.3, K, math.radians(pitch_deg)), K)
    assert fit.height == pytest.approx(1.3, rel=1e-3)
    assert math.degrees(math.acos(float(fit.normal[1]))) == pytest.approx(abs(pitch_deg), abs=0.1)


def test_a_wall_is_not_taken_for_the_road():
    """A fronto-parallel wall fills the region: no level plane, so no height (NaN), no scale."""
    K = torch.tensor([[70.0, 0.0, 63.5], [0.0, 70.0, 31.5], [0.0, 0.0, 1.0]])
    fit = fit_ground_plane(torch.full((H, W), 7.0), K)
    assert math.isnan(fit.height)
    assert math.isnan(metric_scale([fit.height], 1.65))


def test_the_region_without_depth_gives_no_plane():
    K = torch.tensor([[70.0, 0.0, 63.5], [0.0, 70.0, 31.5], [0.0, 0.0, 1.0]])
    depth = torch.zeros(H, W)
    assert math.isnan(fit_ground_plane(depth, K, region=GroundRegion(top=0.5)).height)


def test_the_scale_is_the_median_over_frames_with_a_plane():
    assert metric_scale([0.5, float("nan"), 0.25, 1.0], 1.5) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="camera_height_m"):
        metric_scale([1.0], 0.0)


def test_bad_shapes_are_named():
    with pytest.raises(Exception, match="depth"):
        fit_ground_plane(torch.ones(2, 3, 4), torch.eye(3))
    with pytest.raises(Exception, match="K"):
        fit_ground_plane(torch.ones(4, 4), torch.eye(4))


def test_the_fit_is_deterministic(synthetic):
    depths, K = synthetic
    assert np.isclose(camera_height(depths[0], K), camera_height(depths[0], K))
