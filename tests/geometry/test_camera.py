"""ltmvo.geometry.camera: projection round trips, the warping convention, hand-worked shifts and numerics."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import assume, given
from hypothesis import strategies as st

from ltmvo.errors import ShapeError
from ltmvo.geometry import camera, se3


def intrinsics(fx: float, fy: float, cx: float, cy: float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.tensor([[[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]], dtype=dtype)


@st.composite
def cameras(draw, dtype=torch.float64):
    """(K [1,3,3], H, W) with KITTI-like focal lengths and a principal point anywhere in the image."""
    h, w = draw(st.integers(2, 12)), draw(st.integers(2, 16))
    fx, fy = draw(st.floats(0.3, 2.0)) * w, draw(st.floats(0.3, 2.0)) * h
    cx, cy = draw(st.floats(0.0, w - 1.0)), draw(st.floats(0.0, h - 1.0))
    return intrinsics(fx, fy, cx, cy, dtype), h, w


def random(shape, seed: int, dtype=torch.float64) -> torch.Tensor:
    return torch.rand(shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


@given(cam=cameras(), seed=st.integers(0, 2**31 - 1), batch=st.integers(1, 3))
def test_backproject_then_project_returns_the_pixel_grid(cam, seed, batch):
    K, h, w = cam
    depth = 0.1 + 50.0 * random((batch, 1, h, w), seed)
    points = camera.backproject(depth, K.expand(batch, 3, 3))
    assert points.shape == (batch, 3, h, w)
    torch.testing.assert_close(points[:, 2:], depth)
    pixels, z = camera.project(points, K.expand(batch, 3, 3))
    torch.testing.assert_close(pixels, camera.pixel_grid(h, w, dtype=torch.float64).expand(batch, h, w, 2))
    torch.testing.assert_close(z, depth)


def test_project_hand_worked_point():
    K = intrinsics(100.0, 80.0, 20.0, 10.0)
    pixels, z = camera.project(torch.tensor([1.0, -0.5, 4.0], dtype=torch.float64).view(1, 3, 1, 1), K)
    torch.testing.assert_close(pixels[0, 0, 0], torch.tensor([20.0 + 100.0 / 4.0, 10.0 - 80.0 * 0.5 / 4.0]).double())
    assert z.item() == 4.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@given(cam=cameras(), seed=st.integers(0, 2**31 - 1), depth_scale=st.floats(1e-4, 1e3))
def test_identity_warp_returns_the_source_for_any_positive_depth(dtype, cam, seed, depth_scale):
    K, h, w = cam
    source = random((2, 3, h, w), seed, dtype)
    depth = depth_scale * (0.05 + random((2, 1, h, w), seed + 1, dtype))
    warped, valid = camera.inverse_warp(source, depth, torch.eye(4, dtype=dtype).expand(2, 4, 4), K.to(dtype))
    assert warped.dtype == dtype and valid.dtype == torch.bool
    torch.testing.assert_close(warped, source, atol=1e-5 if dtype == torch.float32 else 1e-10, rtol=0)
    assert valid.all()


@given(
    f=st.floats(5.0, 50.0),
    depth=st.floats(0.5, 20.0),
    shift=st.floats(-6.0, 6.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_x_translation_of_a_fronto_parallel_plane_shifts_columns_by_f_tx_over_z(f, depth, shift, seed):
    """A target pixel u sees the plane point that the source camera, moved by -tx, sees at u + f tx / Z."""
    h, w = 5, 16
    K = intrinsics(f, f, 7.5, 2.0)
    tx = shift * depth / f
    T_t_s = se3.from_vec(torch.tensor([[0.0, 0.0, 0.0, tx, 0.0, 0.0]], dtype=torch.float64))
    source = random((1, 2, h, w), seed)
    warped, valid = camera.inverse_warp(source, torch.full((1, 1, h, w), depth, dtype=torch.float64), T_t_s, K)

    u_src = torch.arange(w, dtype=torch.float64) + shift
    tol = 1e-3  # documented slack of `valid` beyond the outermost pixel centres
    assume(((u_src + tol).abs() > 1e-6).all() and ((u_src - (w - 1 + tol)).abs() > 1e-6).all())
    inside = (u_src >= -tol) & (u_src <= w - 1 + tol)
    assert torch.equal(valid[0, 0], inside.expand(h, w))
    u_clamped = u_src.clamp(0, w - 1)  # what border padding samples
    left = u_clamped.floor().clamp(0, w - 2).long()
    frac = u_clamped - left
    expected = source[..., left] * (1 - frac) + source[..., left + 1] * frac  # linear interpolation in u
    torch.testing.assert_close(warped[..., inside], expected[..., inside], atol=1e-9, rtol=0)
    # Outside the image the border is repeated (padding "border").
    edge = source[..., :1] if shift < 0 else source[..., -1:]
    torch.testing.assert_close(warped[..., ~inside], edge.expand_as(warped)[..., ~inside], atol=1e-9, rtol=0)


def test_hand_worked_bar_moves_four_columns_left():
    # f = 10, Z = 5, tx = +2 m (target->source): f tx / Z = 4 px, so a bar at source column 20
    # appears at target column 16.
    h, w = 4, 32
    source = torch.zeros(1, 1, h, w, dtype=torch.float64)
    source[..., 20] = 1.0
    T_t_s = se3.from_vec(torch.tensor([[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]], dtype=torch.float64))
    warped, _ = camera.inverse_warp(
        source, torch.full((1, 1, h, w), 5.0, dtype=torch.float64), T_t_s, intrinsics(10.0, 10.0, 15.5, 1.5)
    )
    assert warped[0, 0, 0].argmax().item() == 16
    torch.testing.assert_close(warped[0, 0, 0].sum(), torch.tensor(1.0, dtype=torch.float64))


def test_forward_motion_magnifies_about_the_principal_point():
    """The target camera is 2 m ahead of the source: a plane at z = 2 in the target is at z = 4 in the source."""
    K = intrinsics(10.0, 10.0, 4.0, 4.0)
    points_t = camera.backproject(torch.full((1, 1, 9, 9), 2.0, dtype=torch.float64), K)
    T_t_s = se3.from_vec(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 2.0]], dtype=torch.float64))
    source = torch.zeros(1, 1, 9, 9, dtype=torch.float64)
    source[..., 4, 6] = 1.0  # 2 px right of the centre in the source (z = 4) ...
    warped, _ = camera.inverse_warp(source, points_t[:, 2:], T_t_s, K)
    assert warped[0, 0].flatten().argmax().item() == 4 * 9 + 8  # ... is 4 px right in the target (z = 2)


def test_gradcheck_inverse_warp_float64():
    gen = torch.Generator().manual_seed(0)
    source = torch.rand(1, 2, 4, 5, generator=gen, dtype=torch.float64, requires_grad=True)
    depth = (1.0 + torch.rand(1, 1, 4, 5, generator=gen, dtype=torch.float64)).requires_grad_()
    xi = torch.tensor([[0.02, -0.01, 0.03, 0.1, 0.05, -0.05]], dtype=torch.float64, requires_grad=True)
    K = intrinsics(5.0, 5.0, 2.1, 1.4)

    def warp(s, d, v):
        return camera.inverse_warp(s, d, se3.from_vec(v), K)[0]

    assert torch.autograd.gradcheck(warp, (source, depth, xi))


def _finite_values_and_gradients(T: torch.Tensor, depth: torch.Tensor, source: torch.Tensor):
    depth = depth.clone().requires_grad_()
    T = T.clone().requires_grad_()
    source = source.clone().requires_grad_()
    K = intrinsics(8.0, 8.0, 3.5, 2.5, depth.dtype).expand(len(T), 3, 3)
    warped, valid = camera.inverse_warp(source, depth, T, K)
    (warped * torch.linspace(0, 1, warped.numel(), dtype=warped.dtype).view_as(warped)).sum().backward()
    for t in (warped, depth.grad, T.grad, source.grad):
        assert torch.isfinite(t).all()
    return warped, valid


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_points_behind_the_camera_are_invalid_and_finite(dtype):
    T = se3.from_vec(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, -5.0]], dtype=dtype))  # source 5 m ahead
    depth = torch.full((1, 1, 6, 8), 2.0, dtype=dtype)
    depth[..., :3, :] = 5.0  # exactly in the source camera's plane: z = 0
    _, valid = _finite_values_and_gradients(T, depth, torch.rand(1, 3, 6, 8, dtype=dtype))
    assert not valid.any()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_points_leaving_the_image_are_invalid_and_finite(dtype):
    T = se3.from_vec(torch.tensor([[0.0, 0.3, 0.0, 1.5, 0.0, 0.0]], dtype=dtype))
    _, valid = _finite_values_and_gradients(
        T, torch.full((1, 1, 6, 8), 3.0, dtype=dtype), torch.rand(1, 3, 6, 8, dtype=dtype)
    )
    assert not valid.all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_zero_motion_zero_depth_and_constant_image_are_finite(dtype):
    warped, valid = _finite_values_and_gradients(
        torch.eye(4, dtype=dtype)[None],
        torch.zeros(1, 1, 6, 8, dtype=dtype),
        torch.full((1, 3, 6, 8), 0.5, dtype=dtype),
    )
    assert not valid.any()  # every point sits in the camera centre
    torch.testing.assert_close(warped, torch.full_like(warped, 0.5))


def test_intrinsics_batch_of_one_broadcasts():
    source = torch.rand(3, 3, 5, 6)
    K = intrinsics(6.0, 6.0, 2.5, 2.0, torch.float32)
    warped, valid = camera.inverse_warp(source, torch.ones(3, 1, 5, 6), torch.eye(4).expand(3, 4, 4), K)
    assert warped.shape == source.shape and valid.shape == (3, 1, 5, 6)


@given(w=st.integers(2, 2000), h=st.integers(2, 1000), w_new=st.integers(2, 2000), h_new=st.integers(2, 1000))
def test_scale_intrinsics_keeps_the_image_centre_and_scales_focal_lengths(w, h, w_new, h_new):
    K = intrinsics(0.58 * w, 1.92 * h, (w - 1) / 2, (h - 1) / 2)
    K_new = camera.scale_intrinsics(K, w_new / w, h_new / h)
    expected = intrinsics(0.58 * w_new, 1.92 * h_new, (w_new - 1) / 2, (h_new - 1) / 2)
    torch.testing.assert_close(K_new, expected)
    K_corners = camera.scale_intrinsics(K, (w_new - 1) / (w - 1), (h_new - 1) / (h - 1), align_corners=True)
    torch.testing.assert_close(K_corners[..., :2, 2], expected[..., :2, 2])


def test_scale_intrinsics_matches_a_real_resize():
    """A bright pixel downsampled with area averaging lands where the scaled K projects its ray."""
    K = intrinsics(40.0, 40.0, 13.0, 9.0)
    image = torch.zeros(1, 1, 24, 32, dtype=torch.float64)
    image[..., 8:10, 12:14] = 1.0  # a 2x2 blob centred on (u, v) = (12.5, 8.5)
    small = F.interpolate(image, scale_factor=0.5, mode="area")
    assert small[0, 0].flatten().argmax().item() == 4 * 16 + 6  # one pixel (6, 4)
    ray = torch.tensor([(12.5 - 13.0) / 40.0, (8.5 - 9.0) / 40.0, 1.0], dtype=torch.float64).view(1, 3, 1, 1)
    pixels, _ = camera.project(ray, camera.scale_intrinsics(K, 0.5, 0.5))
    torch.testing.assert_close(pixels[0, 0, 0], torch.tensor([6.0, 4.0], dtype=torch.float64))


def test_scale_intrinsics_per_batch_scales():
    K = intrinsics(10.0, 10.0, 4.0, 4.0).expand(2, 3, 3)
    K_new = camera.scale_intrinsics(K, torch.tensor([1.0, 2.0]), torch.tensor([1.0, 0.5]), align_corners=True)
    torch.testing.assert_close(K_new[0], K[0])
    torch.testing.assert_close(K_new[1], intrinsics(20.0, 5.0, 8.0, 2.0)[0])
    with pytest.raises(ValueError, match="sx"):
        camera.scale_intrinsics(K, 0.0, 1.0)


def test_bad_shapes_name_the_argument():
    K = intrinsics(5.0, 5.0, 2.0, 2.0, torch.float32)
    with pytest.raises(ShapeError, match="depth"):
        camera.backproject(torch.ones(1, 5, 5), K)
    with pytest.raises(ShapeError, match="depth_target"):
        camera.inverse_warp(torch.rand(1, 3, 5, 5), torch.ones(1, 1, 4, 5), torch.eye(4)[None], K)
    with pytest.raises(ShapeError, match="T_target_to_source"):
        camera.inverse_warp(torch.rand(2, 3, 5, 5), torch.ones(2, 1, 5, 5), torch.eye(4).expand(3, 4, 4), K)
    with pytest.raises(ShapeError, match="K"):
        camera.project(torch.ones(1, 3, 2, 2), torch.eye(4)[None])
