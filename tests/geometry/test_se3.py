"""ltmvo.geometry.se3: round trips, group laws, the pose convention, references and gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ltmvo.errors import ShapeError
from ltmvo.geometry import se3

DTYPES = [torch.float32, torch.float64]
# round-trip tolerance per dtype
ATOL = {torch.float32: 2e-5, torch.float64: 1e-10}

# Angles hit the interesting places: 0, tiny, around both Taylor thresholds (0.1, 0.5) and near pi.
angles = st.one_of(
    st.sampled_from([0.0, 1e-12, 1e-6, 0.0999, 0.1001, 0.4999, 0.5001, math.pi - 1e-3]),
    st.floats(0.0, math.pi - 1e-3),
)
unit = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda a: sum(x * x for x in a) > 1e-4)
coord = st.floats(-10.0, 10.0)


@st.composite
def six_vectors(draw, batch_shape=st.sampled_from([(), (1,), (3,), (2, 2)])) -> np.ndarray:  # noqa: B008
    """Rotation (|r| < pi) then translation, with random leading dimensions."""
    shape = draw(batch_shape)
    n = int(np.prod(shape)) if shape else 1
    rows = []
    for _ in range(n):
        axis = np.array(draw(unit))
        r = axis / np.linalg.norm(axis) * draw(angles)
        rows.append(np.concatenate([r, [draw(coord), draw(coord), draw(coord)]]))
    return np.stack(rows).reshape(*shape, 6)


def as_tensor(a: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a)).to(dtype)


def eye_like(T: torch.Tensor) -> torch.Tensor:
    return torch.eye(4, dtype=T.dtype).expand_as(T)


@pytest.mark.parametrize("dtype", DTYPES)
@given(v=six_vectors())
def test_from_vec_to_vec_round_trip(dtype, v):
    x = as_tensor(v, dtype)
    T = se3.from_vec(x)
    assert T.shape == (*x.shape[:-1], 4, 4) and T.dtype == dtype
    torch.testing.assert_close(se3.to_vec(T), x, atol=ATOL[dtype], rtol=0)


@given(v=six_vectors(batch_shape=st.just((4,))))
def test_from_vec_matches_scipy_rodrigues(v):
    T = se3.from_vec(as_tensor(v, torch.float64))
    np.testing.assert_allclose(T[:, :3, :3].numpy(), Rotation.from_rotvec(v[:, :3]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[:, :3, 3].numpy(), v[:, 3:], atol=0)
    np.testing.assert_allclose(T[:, 3].numpy(), np.tile([0.0, 0.0, 0.0, 1.0], (4, 1)), atol=0)


@pytest.mark.parametrize("dtype", DTYPES)
@given(xi=six_vectors())
def test_exp_log_round_trip(dtype, xi):
    x = as_tensor(xi, dtype)
    torch.testing.assert_close(se3.log(se3.exp(x)), x, atol=10 * ATOL[dtype], rtol=0)


@given(xi=six_vectors(batch_shape=st.just((3,))))
def test_exp_matches_matrix_exponential_of_the_twist(xi):
    """exp((omega, v)) is expm([[hat(omega), v], [0, 0]]): this fixes the (omega, v) order."""
    x = as_tensor(xi, torch.float64)
    twist = torch.zeros(3, 4, 4, dtype=torch.float64)
    twist[:, :3, :3] = se3.hat(x[:, :3])
    twist[:, :3, 3] = x[:, 3:]
    torch.testing.assert_close(se3.exp(x), torch.linalg.matrix_exp(twist), atol=1e-10, rtol=0)


def test_exp_equals_from_vec_without_rotation_and_differs_with_it():
    xi = torch.tensor([0.0, 0.0, 0.0, 1.0, -2.0, 3.0], dtype=torch.float64)
    torch.testing.assert_close(se3.exp(xi), se3.from_vec(xi))
    xi[2] = 0.5
    assert not torch.allclose(se3.exp(xi)[:3, 3], se3.from_vec(xi)[:3, 3])
    torch.testing.assert_close(se3.exp(xi)[:3, :3], se3.from_vec(xi)[:3, :3])


@given(v=six_vectors(batch_shape=st.just((3,))), angle=st.floats(math.pi - 1e-2, math.pi))
def test_log_exp_returns_the_transform_near_pi(v, angle):
    x = as_tensor(v, torch.float64)
    x[:, :3] = x[:, :3] / x[:, :3].norm(dim=-1, keepdim=True).clamp(min=1e-12) * angle
    x[0, :3] = torch.tensor([angle, 0.0, 0.0], dtype=torch.float64)  # one exact coordinate axis
    T = se3.exp(x)
    torch.testing.assert_close(se3.exp(se3.log(T)), T, atol=1e-9, rtol=0)
    torch.testing.assert_close(se3.from_vec(se3.to_vec(T)), T, atol=1e-9, rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
@given(v=six_vectors())
def test_inverse_is_a_two_sided_inverse(dtype, v):
    T = se3.from_vec(as_tensor(v, dtype))
    T_inv = se3.inverse(T)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(T_inv @ T, eye_like(T), atol=tol, rtol=0)
    torch.testing.assert_close(T @ T_inv, eye_like(T), atol=tol, rtol=0)
    torch.testing.assert_close(T_inv, torch.linalg.inv(T), atol=tol, rtol=0)


@given(a=six_vectors(st.just((2,))), b=six_vectors(st.just((2,))), c=six_vectors(st.just((2,))))
def test_compose_is_associative_and_is_the_matrix_product(a, b, c):
    A, B, C = (se3.from_vec(as_tensor(x, torch.float64)) for x in (a, b, c))
    torch.testing.assert_close(se3.compose(se3.compose(A, B), C), se3.compose(A, se3.compose(B, C)))
    torch.testing.assert_close(se3.compose(A, B), A @ B)


def test_compose_broadcasts_leading_dimensions():
    A = se3.from_vec(torch.randn(3, 1, 6))
    B = se3.from_vec(torch.randn(1, 5, 6))
    assert se3.compose(A, B).shape == (3, 5, 4, 4)


@given(p=six_vectors(st.just((3,))), t=six_vectors(st.just((3,))))
def test_relative_recovers_the_motion_between_trajectory_poses(p, t):
    """P_b = P_a T_{a->b}^{-1} (docs/design.md), so relative(P_a, P_b) must return T_{a->b}."""
    P_a = se3.from_vec(as_tensor(p, torch.float64))
    T = se3.from_vec(as_tensor(t, torch.float64))
    torch.testing.assert_close(se3.relative(P_a, P_a @ se3.inverse(T)), T, atol=1e-10, rtol=0)


def test_relative_maps_points_from_camera_a_to_camera_b():
    # Camera b sits 1 m ahead of camera a (both looking along world +z, camera-to-world poses).
    P_a = torch.eye(4)
    P_b = se3.from_vec(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    point_in_a = torch.tensor([0.5, 0.0, 5.0, 1.0])
    point_in_b = se3.relative(P_a, P_b) @ point_in_a
    torch.testing.assert_close(point_in_b, torch.tensor([0.5, 0.0, 4.0, 1.0]))


@given(v=six_vectors(st.just((4,))))
def test_rotation_angle_is_the_axis_angle_norm(v):
    x = as_tensor(v, torch.float64)
    T = se3.from_vec(x)
    torch.testing.assert_close(se3.rotation_angle(T), x[:, :3].norm(dim=-1), atol=1e-12, rtol=0)
    torch.testing.assert_close(se3.rotation_angle(T[:, :3, :3]), x[:, :3].norm(dim=-1), atol=1e-12, rtol=0)


def test_hat_is_the_cross_product():
    a, b = torch.randn(5, 3, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
    torch.testing.assert_close((se3.hat(a) @ b.unsqueeze(-1)).squeeze(-1), torch.linalg.cross(a, b))


@pytest.mark.parametrize("fn", [se3.from_vec, se3.exp])
@pytest.mark.parametrize("rotation_scale", [0.0, 1e-4, 0.3, 2.0])
def test_gradcheck_float64(fn, rotation_scale):
    gen = torch.Generator().manual_seed(0)
    v = torch.randn(3, 6, generator=gen, dtype=torch.float64)
    v[:, :3] *= rotation_scale
    assert torch.autograd.gradcheck(fn, (v.requires_grad_(),))


@pytest.mark.parametrize("scale", [0.3, 2.0])
def test_gradcheck_log_and_to_vec(scale):
    gen = torch.Generator().manual_seed(1)
    v = torch.randn(2, 6, generator=gen, dtype=torch.float64)
    v[:, :3] *= scale
    T = se3.from_vec(v).requires_grad_()
    assert torch.autograd.gradcheck(se3.log, (T,))
    assert torch.autograd.gradcheck(se3.to_vec, (T,))


@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_are_finite_at_zero_motion(dtype):
    zero = torch.zeros(2, 6, dtype=dtype, requires_grad=True)
    for fn in (se3.from_vec, se3.exp):
        (g,) = torch.autograd.grad((fn(zero) * torch.randn(2, 4, 4, dtype=dtype)).sum(), zero)
        assert torch.isfinite(g).all()
    identity = torch.eye(4, dtype=dtype).repeat(2, 1, 1).requires_grad_()
    for fn in (se3.to_vec, se3.log, se3.rotation_angle, se3.inverse):
        out = fn(identity)
        assert torch.isfinite(out).all()
        (g,) = torch.autograd.grad((out * torch.randn_like(out)).sum(), identity)
        assert torch.isfinite(g).all()


def test_from_vec_gradient_at_zero_is_the_generator():
    """d R(r) / d r_x at r = 0 is hat(e_x): the Taylor branch gives the exact derivative."""
    r = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    jac = torch.autograd.functional.jacobian(se3.from_vec, r)  # [4, 4, 6]
    torch.testing.assert_close(jac[:3, :3, 0], se3.hat(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)))
    torch.testing.assert_close(jac[:3, 3, 3:], torch.eye(3, dtype=torch.float64))


@pytest.mark.parametrize(
    ("fn", "arg"),
    [
        (se3.from_vec, torch.zeros(5)),
        (se3.exp, torch.zeros(2, 3)),
        (se3.to_vec, torch.zeros(3, 3)),
        (se3.log, torch.zeros(4, 3)),
        (se3.inverse, torch.zeros(2, 4)),
        (se3.hat, torch.zeros(4)),
    ],
)
def test_bad_shapes_raise_shape_error_naming_the_argument(fn, arg):
    with pytest.raises(ShapeError, match=r"expected shape"):
        fn(arg)


def test_relative_names_the_bad_argument():
    with pytest.raises(ShapeError, match="P_b"):
        se3.relative(torch.eye(4), torch.eye(3))
