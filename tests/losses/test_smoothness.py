"""ltmvo.losses.smoothness: Monodepth2's edge-aware smoothness on mean-normalised disparity."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.errors import ShapeError
from ltmvo.losses.smoothness import edge_aware_smoothness

seeds = st.integers(0, 2**31 - 1)
sizes = st.tuples(st.integers(1, 3), st.integers(2, 9), st.integers(2, 9))


def rand(shape, seed: int) -> torch.Tensor:
    return torch.rand(shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def monodepth2_smoothness(disp: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
    """get_smooth_loss of Monodepth2 after its mean normalisation, written out."""
    disp = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    gdx = (disp[..., :, :-1] - disp[..., :, 1:]).abs()
    gdy = (disp[..., :-1, :] - disp[..., 1:, :]).abs()
    gix = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(1, keepdim=True)
    giy = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(1, keepdim=True)
    return (gdx * torch.exp(-gix)).mean() + (gdy * torch.exp(-giy)).mean()


@given(size=sizes, seed=seeds)
def test_matches_monodepth2_formula(size, seed):
    b, h, w = size
    disp, img = rand((b, 1, h, w), seed), rand((b, 3, h, w), seed + 1)
    loss = edge_aware_smoothness(disp, img)
    assert loss.shape == () and loss >= 0
    torch.testing.assert_close(loss, monodepth2_smoothness(disp, img), atol=1e-12, rtol=0)


@given(size=sizes, seed=seeds, scale=st.floats(0.1, 1e3))
def test_invariant_to_the_scale_of_the_disparity(size, seed, scale):
    b, h, w = size
    disp, img = 0.1 + rand((b, 1, h, w), seed), rand((b, 3, h, w), seed + 1)
    # Exact but for the 1e-7 in the normaliser: relative change <= 1e-7 / (scale * mean(d)) <= 1e-5.
    torch.testing.assert_close(
        edge_aware_smoothness(scale * disp, img), edge_aware_smoothness(disp, img), rtol=2e-5, atol=0
    )


def test_zero_for_constant_disparity_and_positive_otherwise():
    img = rand((2, 3, 6, 7), 0)
    assert edge_aware_smoothness(torch.full((2, 1, 6, 7), 0.3, dtype=torch.float64), img) == 0
    assert edge_aware_smoothness(rand((2, 1, 6, 7), 1), img) > 0


def test_disparity_edges_cost_less_on_image_edges():
    disp = torch.ones(1, 1, 8, 8, dtype=torch.float64)
    disp[..., 4:] = 2.0  # a depth discontinuity between columns 3 and 4
    flat = torch.full((1, 3, 8, 8), 0.5, dtype=torch.float64)
    edge = flat.clone()
    edge[..., 4:] = 1.0  # an image edge at the same place
    on_edge, off_edge = edge_aware_smoothness(disp, edge), edge_aware_smoothness(disp, flat)
    torch.testing.assert_close(on_edge, off_edge * torch.exp(torch.tensor(-0.5, dtype=torch.float64)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_finite_for_zero_disparity_and_constant_images(dtype):
    for disp in (torch.zeros(1, 1, 5, 6, dtype=dtype), torch.full((1, 1, 5, 6), 0.7, dtype=dtype)):
        disp.requires_grad_()
        loss = edge_aware_smoothness(disp, torch.zeros(1, 3, 5, 6, dtype=dtype))
        (grad,) = torch.autograd.grad(loss, disp)
        assert torch.isfinite(loss) and torch.isfinite(grad).all()


def test_bad_shapes_name_the_argument():
    with pytest.raises(ShapeError, match="disp"):
        edge_aware_smoothness(torch.rand(1, 2, 4, 4), torch.rand(1, 3, 4, 4))
    with pytest.raises(ShapeError, match="image"):
        edge_aware_smoothness(torch.rand(1, 1, 4, 4), torch.rand(1, 3, 4, 5))
    with pytest.raises(ShapeError, match="image"):
        edge_aware_smoothness(torch.rand(2, 1, 4, 4), torch.rand(1, 3, 4, 4))
