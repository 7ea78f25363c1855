"""Flying shapes: the flow is exact, pairs are a function of the seed, bad arguments are named."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from ltmvo.pretraining.flying_shapes import FlyingShapes
from ltmvo.pretraining.photometric import Photometric


def warp_back(image2: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """Frame 2 sampled at p + flow(p): ``[B, 3, H, W]``."""
    _, _, h, w = image2.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    grid = torch.stack([(u + flow[:, 0]) / (w - 1) * 2 - 1, (v + flow[:, 1]) / (h - 1) * 2 - 1], dim=-1)
    return F.grid_sample(image2, grid, mode="bilinear", align_corners=True)


def photometric_error(pair, flow: torch.Tensor) -> float:
    """Mean absolute difference of frame 1 and frame 2 warped back by ``flow``, on valid pixels."""
    difference = (warp_back(pair.image2, flow) - pair.image1).abs().mean(dim=1, keepdim=True)
    return float(difference[pair.valid].mean())


@pytest.fixture(scope="module")
def clean_pairs():
    # the photometric changes are on (they are per-pixel functions and keep the flow exact); only the
    # per-frame noise is off
    return FlyingShapes(64, 128, seed=3, noise=False).batch(range(12))


def test_flow_is_exact_on_valid_pixels(clean_pairs):
    exact = photometric_error(clean_pairs, clean_pairs.flow)
    zero = photometric_error(clean_pairs, torch.zeros_like(clean_pairs.flow))
    shifted = photometric_error(clean_pairs, clean_pairs.flow + 0.5)
    # what bilinear interpolation of frame 2's band-limited textures leaves (wavelengths >= 2.5 px)
    assert exact < 0.01, exact
    assert zero > 5 * exact and shifted > 3 * exact, (exact, zero, shifted)


def test_flow_is_exact_without_augmentation():
    pairs = FlyingShapes(48, 80, seed=1, augment=False).batch(range(8))
    exact = photometric_error(pairs, pairs.flow)
    assert exact < 0.01 and photometric_error(pairs, pairs.flow * 0.7) > 2 * exact


def test_valid_marks_pixels_that_leave_the_image(clean_pairs):
    target = clean_pairs.flow + torch.stack(
        torch.meshgrid(torch.arange(64.0), torch.arange(128.0), indexing="ij")[::-1]
    )  # where each pixel lands, (u, v)
    outside = (target[:, 0] < 0) | (target[:, 0] > 127) | (target[:, 1] < 0) | (target[:, 1] > 63)
    assert outside.any()
    assert not clean_pairs.valid[:, 0][outside].any()
    assert 0.5 < clean_pairs.valid.float().mean() < 0.98  # occlusions and edges, not everything


def test_valid_excludes_motion_boundaries():
    # at a flow discontinuity a pixel mixes two layers in one frame or the other
    pairs = FlyingShapes(64, 128, seed=5, augment=False).batch(range(16))
    jump = torch.linalg.vector_norm(pairs.flow[..., 1:] - pairs.flow[..., :-1], dim=1) > 0.3
    boundary = torch.zeros_like(pairs.valid[:, 0])
    boundary[..., 1:] |= jump
    boundary[..., :-1] |= jump
    assert boundary.sum() > 1000
    assert pairs.valid[:, 0][boundary].float().mean() < 0.1


def test_shapes_dtypes_and_range():
    data = FlyingShapes(40, 72, seed=0)
    pair = data[5]
    assert pair.image1.shape == pair.image2.shape == (3, 40, 72) and pair.image1.dtype == torch.float32
    assert pair.flow.shape == (2, 40, 72) and pair.valid.shape == (1, 40, 72) and pair.valid.dtype == torch.bool
    assert 0 <= float(pair.image1.min()) and float(pair.image2.max()) <= 1
    batch = data.batch([5, 6])
    assert batch.image1.shape == (2, 3, 40, 72) and batch.valid.shape == (2, 1, 40, 72)
    for a, b in zip(batch, pair, strict=True):
        assert torch.equal(a[0], b)  # an item does not depend on the batch around it


def test_deterministic_per_seed_and_different_across_seeds_and_splits():
    a = FlyingShapes(32, 64, seed=7)[3]
    b = FlyingShapes(32, 64, seed=7)[3]
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    assert not torch.equal(a.image1, FlyingShapes(32, 64, seed=8)[3].image1)
    assert not torch.equal(a.flow, FlyingShapes(32, 64, seed=7)[4].flow)
    assert not torch.equal(a.image1, FlyingShapes(32, 64, seed=7, split="held_out")[3].image1)


def test_displacements_cover_the_documented_range_and_scale_with_width():
    small = FlyingShapes(64, 128, seed=0, augment=False).batch(range(48)).flow.norm(dim=1)
    large = FlyingShapes(128, 256, seed=0, augment=False).batch(range(48)).flow.norm(dim=1)
    p5, p50, p95 = np.percentile(small.numpy(), [5, 50, 95])
    assert 0.2 < p5 < 1.0 and 1.5 < p50 < 4.0 and 5.0 < p95 < 11.0, (p5, p50, p95)
    # the same scenes at twice the size: every displacement doubles
    assert np.percentile(large.numpy(), 50) == pytest.approx(2 * p50, rel=0.1)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"height": 0, "width": 64}, "height"),
        ({"height": 64, "width": -1}, "width"),
        ({"height": 64.0, "width": 64}, "height"),
        ({"height": 64, "width": 64, "shapes": (3, 2)}, "shapes"),
        ({"height": 64, "width": 64, "shapes": (0, 17)}, "shapes"),
        ({"height": 64, "width": 64, "shapes": 5}, "shapes"),
        ({"height": 64, "width": 64, "seed": -1}, "seed"),
        ({"height": 64, "width": 64, "textures": 0}, "textures"),
        ({"height": 64, "width": 64, "split": "test"}, "split"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FlyingShapes(**kwargs)


def test_bad_indices_are_refused():
    data = FlyingShapes(16, 16, length=4)
    with pytest.raises(IndexError, match="index"):
        data[4]
    with pytest.raises(TypeError, match="index"):
        data[1.0]
    with pytest.raises(ValueError, match="indices"):
        data.batch([])


@settings(max_examples=15, deadline=None)
@given(
    brightness=st.floats(-0.5, 0.5),
    contrast=st.floats(-0.8, 0.4),
    colour=st.tuples(*[st.floats(0.5, 2.0)] * 3),
    gamma=st.floats(0.7, 1.5),
)
def test_photometric_change_is_one_function_of_the_value(brightness, contrast, colour, gamma):
    # the same value gives the same output wherever and in whichever frame it is
    change = Photometric(brightness, contrast, colour, gamma, noise_std=0.0)
    values = np.random.default_rng(0).random((1, 4, 5, 3), dtype=np.float32)
    frames = np.concatenate([values, values[:, ::-1, ::-1]])
    out = change.apply(frames.copy())
    np.testing.assert_allclose(out[0], out[1][::-1, ::-1], atol=1e-6)
    assert out.min() >= 0 and out.max() <= 1
