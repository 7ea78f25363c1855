"""ltmvo.losses.photometric: SSIM parity with Monodepth2, rho, per-pixel minimum and auto-masking."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from ltmvo.errors import ShapeError
from ltmvo.losses.photometric import min_reprojection, photometric_error, ssim

sizes = st.tuples(st.integers(1, 2), st.integers(1, 3), st.integers(2, 9), st.integers(2, 9))
seeds = st.integers(0, 2**31 - 1)


def images(shape, seed: int, dtype=torch.float64, count: int = 1) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return [torch.rand(shape, generator=gen, dtype=dtype) for _ in range(count)]


def monodepth2_ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The SSIM index of Monodepth2's layers.SSIM, written out: reflection pad, 3x3 average pools."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")

    def pool(t):
        return F.avg_pool2d(t, 3, stride=1)

    mu_x, mu_y = pool(x), pool(y)
    sigma_x = pool(x**2) - mu_x**2
    sigma_y = pool(y**2) - mu_y**2
    sigma_xy = pool(x * y) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sigma_x + sigma_y + c2))


@given(shape=sizes, seed=seeds)
def test_ssim_matches_monodepth2_formula(shape, seed):
    x, y = images(shape, seed, count=2)
    out = ssim(x, y)
    assert out.shape == shape
    torch.testing.assert_close(out, monodepth2_ssim(x, y), atol=1e-11, rtol=0)
    x32, y32 = x.float(), y.float()
    torch.testing.assert_close(ssim(x32, y32), monodepth2_ssim(x32, y32), atol=1e-3, rtol=0)


@given(shape=sizes, seed=seeds)
def test_ssim_statistics_equal_kornia_box_blur(shape, seed):
    """The pooled statistics are kornia's 3x3 reflect box blur (the SSIM of docs/design.md)."""
    from kornia.filters import box_blur

    x, y = images(shape, seed, count=2)

    def mean(t):
        return box_blur(t, 3, border_type="reflect")

    mu_x, mu_y = mean(x), mean(y)
    c1, c2 = 0.01**2, 0.03**2
    expected = ((2 * mu_x * mu_y + c1) * (2 * (mean(x * y) - mu_x * mu_y) + c2)) / (
        (mu_x**2 + mu_y**2 + c1) * (mean(x * x) - mu_x**2 + mean(y * y) - mu_y**2 + c2)
    )
    torch.testing.assert_close(ssim(x, y), expected, atol=1e-10, rtol=0)


def test_ssim_differs_from_a_gaussian_window():
    """Guards the 3x3 box: kornia's metrics.ssim (Gaussian sigma 1.5) is a different index."""
    from kornia.metrics import ssim as kornia_ssim

    x, y = images((1, 3, 16, 16), 0, count=2)
    assert (ssim(x, y) - kornia_ssim(x, y, 3)).abs().max() > 1e-3


@given(shape=sizes, seed=seeds)
def test_ssim_of_an_image_with_itself_is_one(shape, seed):
    (x,) = images(shape, seed)
    torch.testing.assert_close(ssim(x, x), torch.ones(shape, dtype=x.dtype), atol=1e-12, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@given(shape=sizes, seed=seeds, contrast=st.floats(0.0, 1.0))
def test_ssim_is_symmetric_and_bounded(dtype, shape, seed, contrast):
    x, y = images(shape, seed, dtype, count=2)
    y = 0.5 + contrast * (y - 0.5)  # includes constant images (contrast 0)
    a, b = ssim(x, y), ssim(y, x)
    torch.testing.assert_close(a, b, atol=1e-6 if dtype == torch.float32 else 1e-14, rtol=0)
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    assert torch.isfinite(a).all()
    assert (a >= -1 - tol).all() and (a <= 1 + tol).all()


def test_ssim_hand_worked_opposite_stripes():
    # Every 3x3 window of 1,0,1 / 0,1,0 stripes: means 2/3 and 1/3 (or swapped), variances 2/9,
    # covariance -2/9, so SSIM = (4/9 + C1)/(5/9 + C1) * (-4/9 + C2)/(4/9 + C2) ~ -0.797.
    x = torch.zeros(1, 1, 6, 6, dtype=torch.float64)
    x[..., ::2] = 1.0
    c1, c2 = 0.01**2, 0.03**2
    expected = (4 / 9 + c1) / (5 / 9 + c1) * (-4 / 9 + c2) / (4 / 9 + c2)
    torch.testing.assert_close(ssim(x, 1.0 - x), torch.full_like(x, expected), atol=1e-12, rtol=0)


@pytest.mark.parametrize("norm", ["l1", "l2"])
@given(shape=sizes, seed=seeds, alpha=st.floats(0.0, 1.0))
def test_photometric_error_is_nonnegative_and_zero_for_equal_images(norm, shape, seed, alpha):
    x, y = images(shape, seed, count=2)
    err = photometric_error(x, y, alpha, norm)
    assert err.shape == (shape[0], 1, shape[2], shape[3])
    assert (err >= 0).all()
    assert photometric_error(x, x, alpha, norm).abs().max() == 0


@given(shape=sizes, seed=seeds)
def test_photometric_error_terms(shape, seed):
    x, y = images(shape, seed, count=2)
    diff = (x - y).abs()
    torch.testing.assert_close(photometric_error(x, y, 0.0, "l1"), diff.mean(1, keepdim=True))
    torch.testing.assert_close(photometric_error(x, y, 0.0, "l2"), (diff**2).mean(1, keepdim=True))
    ssim_term = ((1 - monodepth2_ssim(x, y)) / 2).clamp(0, 1).mean(1, keepdim=True)
    torch.testing.assert_close(photometric_error(x, y, 1.0), ssim_term, atol=1e-11, rtol=0)
    torch.testing.assert_close(
        photometric_error(x, y), 0.85 * ssim_term + 0.15 * (diff**2).mean(1, keepdim=True), atol=1e-11, rtol=0
    )


def test_photometric_error_rejects_bad_arguments():
    x = torch.rand(1, 3, 4, 4)
    with pytest.raises(ValueError, match="norm"):
        photometric_error(x, x, norm="l3")
    with pytest.raises(ValueError, match="alpha"):
        photometric_error(x, x, alpha=1.5)
    with pytest.raises(ShapeError, match="target"):
        photometric_error(x, torch.rand(1, 3, 4, 5))
    with pytest.raises(ShapeError, match="pred"):
        photometric_error(torch.rand(3, 4, 4), x)


@pytest.mark.parametrize("with_identity", [False, True])
@given(seed=seeds, n_sources=st.integers(1, 3), norm=st.sampled_from(["l1", "l2"]))
def test_min_reprojection_is_at_most_every_sources_error(with_identity, seed, n_sources, norm):
    target, *sources = images((2, 3, 6, 7), seed, count=1 + 2 * n_sources)
    warped, identity = sources[:n_sources], sources[n_sources:]
    gen = torch.Generator().manual_seed(seed)
    loss, mask = min_reprojection(target, warped, identity if with_identity else None, norm=norm, generator=gen)
    assert loss.shape == mask.shape == (2, 1, 6, 7) and mask.dtype == torch.bool
    errors = [photometric_error(w, target, norm=norm) for w in warped]
    for err in errors:
        assert (loss <= err).all()
    if with_identity:
        for s in identity:
            assert (loss <= photometric_error(s, target, norm=norm)).all()
        best_warped = torch.cat(errors, 1).min(1, keepdim=True).values
        torch.testing.assert_close(loss[mask], best_warped[mask])
    else:
        assert mask.all()
        torch.testing.assert_close(loss, torch.cat(errors, 1).min(1, keepdim=True).values)


@given(
    seed=seeds,
    top=st.integers(0, 5),
    left=st.integers(0, 5),
    height=st.integers(3, 8),
    width=st.integers(3, 8),
    perfect_warp=st.booleans(),
)
def test_automask_is_false_wherever_an_identity_source_equals_the_target(seed, top, left, height, width, perfect_warp):
    target, other, warped = images((1, 3, 10, 10), seed, count=3)
    identity = other.clone()
    identity[..., top : top + height, left : left + width] = target[..., top : top + height, left : left + width]
    if perfect_warp:
        warped = target.clone()  # even a perfect warp must not beat a static pixel
    _, mask = min_reprojection(target, [warped], [identity], generator=torch.Generator().manual_seed(seed))
    # The SSIM window is 3x3, so the pixels whose whole neighbourhood is equal have zero identity error.
    bottom, right = min(top + height, 10), min(left + width, 10)
    interior = mask[..., top + 1 : bottom - 1, left + 1 : right - 1]
    assert interior.numel() > 0 and not interior.any()


def test_automask_is_true_where_only_the_warp_explains_the_target():
    (target,) = images((1, 3, 8, 8), 3)
    identity = (target + 0.5) % 1.0  # |difference| = 0.5 everywhere
    loss, mask = min_reprojection(target, [target.clone()], [identity])
    assert mask.all()
    assert loss.abs().max() == 0


def test_min_reprojection_is_deterministic_given_a_generator_and_noise_is_tiny():
    target, warped, identity = images((1, 3, 8, 8), 5, count=3)
    identity = 0.999 * target + 0.001 * identity  # identity wins almost everywhere: the noise shows
    runs = [
        min_reprojection(target, [warped], [identity], generator=torch.Generator().manual_seed(7)) for _ in range(2)
    ]
    torch.testing.assert_close(runs[0][0], runs[1][0], atol=0, rtol=0)
    assert torch.equal(runs[0][1], runs[1][1])
    identity_error = photometric_error(identity, target)
    offset = identity_error - runs[0][0]
    wins = ~runs[0][1]
    assert wins.any()
    assert (offset[wins] >= 0).all() and (offset[wins] < 1e-4).all() and (offset[wins] > 0).any()


def test_min_reprojection_gradients_reach_only_the_winning_warp():
    target, noise_a, noise_b = images((1, 3, 8, 12), 11, count=3)
    near = target + 0.02 * (noise_a - noise_b)
    a = torch.where(torch.arange(12) < 6, near, noise_a).requires_grad_()  # close on the left half
    b = torch.where(torch.arange(12) >= 6, near, noise_b).requires_grad_()  # close on the right half
    loss, mask = min_reprojection(target, [a, b], None)
    assert mask.all()
    loss.mean().backward()
    # A pixel reaches the loss through the 3x3 SSIM windows of its neighbours, so two columns away
    # from the seam only the winning source has gradient.
    assert (a.grad[..., 8:] == 0).all() and (b.grad[..., :4] == 0).all()
    assert (a.grad[..., :4].abs().sum() > 0) and (b.grad[..., 8:].abs().sum() > 0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("value", [0.0, 0.5, 1.0])
def test_constant_images_give_finite_values_and_gradients(dtype, value):
    target = torch.full((1, 3, 5, 6), value, dtype=dtype)
    warped = torch.full((1, 3, 5, 6), value, dtype=dtype, requires_grad=True)
    other = torch.full((1, 3, 5, 6), 1.0 - value, dtype=dtype, requires_grad=True)
    for norm in ("l1", "l2"):
        loss, _ = min_reprojection(target, [warped, other], [target.clone()], norm=norm)
        grads = torch.autograd.grad(loss.mean() + photometric_error(other, target, norm=norm).mean(), [warped, other])
        assert torch.isfinite(loss).all()
        assert all(torch.isfinite(g).all() for g in grads)
    assert torch.isfinite(ssim(target, other)).all()


def test_min_reprojection_rejects_bad_arguments():
    t = torch.rand(1, 3, 4, 4)
    with pytest.raises(ValueError, match="warped"):
        min_reprojection(t, [], None)
    with pytest.raises(ShapeError, match=r"warped\[1\]"):
        min_reprojection(t, [t, torch.rand(1, 3, 4, 5)], None)
    with pytest.raises(ShapeError, match=r"identity\[0\]"):
        min_reprojection(t, [t], [torch.rand(2, 3, 4, 4)])
    with pytest.raises(ValueError, match="identity"):
        min_reprojection(t, [t], [])


def autograd_photometric_error(pred, target, alpha, norm):
    """rho through autograd alone, on Monodepth2's SSIM: the reference for the hand-written gradients."""
    diff = (pred - target).abs()
    pixel = diff if norm == "l1" else diff * diff
    ssim_term = ((1.0 - monodepth2_ssim(pred, target.expand_as(pred))) * 0.5).clamp(0.0, 1.0)
    return alpha * ssim_term.mean(1, keepdim=True) + (1.0 - alpha) * pixel.mean(1, keepdim=True)


@settings(max_examples=30, deadline=None)
@given(shape=sizes, seed=seeds, broadcast=st.booleans())
def test_ssim_gradients_pass_gradcheck_and_equal_autograds(shape, seed, broadcast):
    x, y, weights = images(shape, seed, count=3)
    if broadcast:  # one x compared with every y
        x = x[:1]
    x.requires_grad_(), y.requires_grad_()
    assert torch.autograd.gradcheck(ssim, (x, y))
    ours = torch.autograd.grad((ssim(x, y) * weights).sum(), (x, y))
    reference = torch.autograd.grad((monodepth2_ssim(x.expand_as(y), y) * weights).sum(), (x, y))
    for a, b in zip(ours, reference):
        torch.testing.assert_close(a, b, atol=1e-11, rtol=0)


@settings(max_examples=30, deadline=None)
@given(
    shape=sizes,
    seed=seeds,
    alpha=st.sampled_from([0.0, 0.85, 1.0]),
    norm=st.sampled_from(["l1", "l2"]),
    broadcast=st.booleans(),
)
def test_photometric_error_gradients_equal_autograds(shape, seed, alpha, norm, broadcast):
    pred, target = images(shape, seed, count=2)
    if broadcast:
        target = target[:1]
    pred.requires_grad_(), target.requires_grad_()
    weights = images((shape[0], 1, *shape[2:]), seed + 1)[0]
    assert torch.autograd.gradcheck(lambda p, t: photometric_error(p, t, alpha, norm), (pred, target))
    ours = torch.autograd.grad((photometric_error(pred, target, alpha, norm) * weights).sum(), (pred, target))
    reference = torch.autograd.grad(
        (autograd_photometric_error(pred, target, alpha, norm) * weights).sum(), (pred, target)
    )
    for a, b in zip(ours, reference):
        torch.testing.assert_close(a, b, atol=1e-11, rtol=0)


def test_photometric_error_with_one_target_equals_the_expanded_target():
    pred, target = images((4, 3, 6, 7), 3, count=2)
    shared = photometric_error(pred, target[:1], 0.85, "l2")
    torch.testing.assert_close(
        shared, photometric_error(pred, target[:1].expand_as(pred).contiguous(), 0.85, "l2"), atol=0, rtol=0
    )
    with pytest.raises(ShapeError, match="target"):
        photometric_error(pred, target[:2])
