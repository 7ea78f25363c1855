"""SE(3) operations on plain batched 4x4 tensors.

Conventions (shared by all of ltmvo):

- A pose ``T_a_b`` (T_{a->b}) is a ``[..., 4, 4]`` rigid transform acting on column vectors from the
  left, mapping a point in camera a to camera b: X_b = T_{a->b} X_a. Composition is matrix
  product: T_{a->c} = T_{b->c} @ T_{a->b}.
- Trajectories are camera-to-world poses P_t; the motion between two frames is
  T_{a->b} = P_b^{-1} P_a (:func:`relative`).
- A 6-vector *pose parameter* (:func:`from_vec` / :func:`to_vec`) is (rx, ry, rz, tx, ty, tz): an
  axis-angle rotation in radians (right-hand rule) followed by the translation **as is**, i.e.
  T = [R(r) | t]. This is Monodepth2's pose-network output, not the SE(3) exponential.
- A 6-vector *twist* (:func:`exp` / :func:`log`) is xi = (omega, v) with the **rotation first**, in
  the same slot order as :func:`from_vec`; exp(xi) = [R(omega) | V(omega) v]. (kornia's ``Se3`` puts
  the translation part first; ours does not.) For omega = 0 both parametrisations agree.

Every function accepts any number of leading batch dimensions (including none), works in float32
and float64 and is differentiable, with finite gradients at the identity.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle

from ltmvo.errors import check_shape

__all__ = ["compose", "exp", "from_vec", "hat", "inverse", "log", "relative", "rotation_angle", "to_vec"]


def _assemble(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """[..., 3, 3] and [..., 3] -> [..., 4, 4] homogeneous transform (differentiable)."""
    top = torch.cat([rotation, translation.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric cross-product matrix: ``hat(w) @ x == cross(w, x)``.

    Args:
        w: vectors, shape ``[..., 3]``.

    Returns:
        ``[..., 3, 3]`` matrices ``[[0, -wz, wy], [wz, 0, -wx], [-wy, wx, 0]]``.

    Example:
        >>> hat(torch.tensor([0.0, 0.0, 1.0]))
        tensor([[ 0., -1.,  0.],
                [ 1.,  0., -0.],
                [-0.,  0.,  0.]])
    """
    check_shape(w, ["*", 3], "w")
    wx, wy, wz = w.unbind(-1)
    zero = torch.zeros_like(wx)
    return torch.stack(
        [
            torch.stack([zero, -wz, wy], dim=-1),
            torch.stack([wz, zero, -wx], dim=-1),
            torch.stack([-wy, wx, zero], dim=-1),
        ],
        dim=-2,
    )


def from_vec(v: torch.Tensor) -> torch.Tensor:
    """6-vector (axis-angle, translation) -> 4x4 transform ``[R(r) | t]``.

    R comes from Rodrigues' formula (kornia's ``axis_angle_to_rotation_matrix``, which switches to a
    Taylor expansion near zero, so the gradient at r = 0 is finite and exact).

    Args:
        v: ``[..., 6]`` as (rx, ry, rz, tx, ty, tz); rotation in radians.

    Returns:
        ``[..., 4, 4]`` rigid transforms.

    Example:
        >>> from_vec(torch.zeros(2, 6)).shape
        torch.Size([2, 4, 4])
    """
    check_shape(v, ["*", 6], "v")
    return _assemble(axis_angle_to_rotation_matrix(v[..., :3]), v[..., 3:])


def to_vec(T: torch.Tensor) -> torch.Tensor:
    """4x4 transform -> 6-vector (axis-angle, translation); the inverse of :func:`from_vec`.

    The rotation vector has angle in [0, pi] (kornia's quaternion route, robust near 0 and near pi);
    at exactly pi its sign is arbitrary, since r and -r are the same rotation there.

    Args:
        T: ``[..., 4, 4]`` rigid transforms (the bottom row is not read).

    Returns:
        ``[..., 6]`` as (rx, ry, rz, tx, ty, tz).

    Example:
        >>> v = torch.tensor([0.1, -0.2, 0.3, 1.0, 2.0, 3.0])
        >>> torch.allclose(to_vec(from_vec(v)), v, atol=1e-6)
        True
    """
    check_shape(T, ["*", 4, 4], "T")
    return torch.cat([rotation_matrix_to_axis_angle(T[..., :3, :3]), T[..., :3, 3]], dim=-1)


def inverse(T: torch.Tensor) -> torch.Tensor:
    """Closed-form inverse of a rigid transform: ``[R^T | -R^T t]``.

    Args:
        T: ``[..., 4, 4]`` T_{a->b}.

    Returns:
        ``[..., 4, 4]`` T_{b->a}.

    Example:
        >>> T = from_vec(torch.tensor([0.1, 0.2, 0.3, 1.0, 0.0, -1.0]))
        >>> torch.allclose(inverse(T) @ T, torch.eye(4), atol=1e-6)
        True
    """
    check_shape(T, ["*", 4, 4], "T")
    rt = T[..., :3, :3].transpose(-1, -2)
    return _assemble(rt, -(rt @ T[..., :3, 3:]).squeeze(-1))


def compose(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Compose two transforms: ``A @ B`` (apply B first), broadcasting leading dimensions.

    With A = T_{b->c} and B = T_{a->b} the result is T_{a->c}.

    Args:
        A: ``[..., 4, 4]``.
        B: ``[..., 4, 4]``.

    Returns:
        ``[..., 4, 4]`` the product.

    Example:
        >>> compose(torch.eye(4), torch.eye(4).expand(3, 4, 4)).shape
        torch.Size([3, 4, 4])
    """
    check_shape(A, ["*", 4, 4], "A")
    check_shape(B, ["*", 4, 4], "B")
    return A @ B


def relative(P_a: torch.Tensor, P_b: torch.Tensor) -> torch.Tensor:
    """Relative motion T_{a->b} = P_b^{-1} P_a between two camera-to-world poses.

    Args:
        P_a: ``[..., 4, 4]`` camera-to-world pose of camera a.
        P_b: ``[..., 4, 4]`` camera-to-world pose of camera b.

    Returns:
        ``[..., 4, 4]`` T_{a->b}, mapping points in camera a to camera b.

    Example:
        >>> P0 = torch.eye(4)
        >>> P1 = from_vec(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))  # camera 1 is 1 m ahead
        >>> relative(P0, P1)[2, 3]  # a point at z = 0 in camera 0 is at z = -1 in camera 1
        tensor(-1.)
    """
    check_shape(P_a, ["*", 4, 4], "P_a")
    check_shape(P_b, ["*", 4, 4], "P_b")
    return inverse(P_b) @ P_a


# Below these angles the closed-form coefficients lose digits to cancellation, and the Taylor series
# (kept to theta^8) is accurate to rounding: its first dropped term at the threshold is ~1e-16
# relative in float64 and ~1e-10 relative in float32.
def _taylor_threshold(dtype: torch.dtype) -> float:
    return 0.1 if dtype == torch.float64 else 0.5


def _series(theta2: torch.Tensor, coeffs: tuple[float, ...]) -> torch.Tensor:
    """sum_k coeffs[k] * theta2**k, by Horner's rule."""
    out = torch.full_like(theta2, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        out = out * theta2 + c
    return out


def _split(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(small-angle mask, theta) where the closed-form branch never sees theta = 0 (finite grads)."""
    small = theta2 < _taylor_threshold(theta2.dtype) ** 2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    return small, theta


def _left_jacobian_coeffs(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """b = (1 - cos t)/t^2, c = (t - sin t)/t^3 of V = I + b W + c W^2."""
    small, theta = _split(theta2)
    half_sin = torch.sin(0.5 * theta)
    b_exact = 2.0 * half_sin * half_sin / (theta * theta)
    c_exact = (theta - torch.sin(theta)) / (theta * theta * theta)
    b_series = _series(theta2, (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800))
    c_series = _series(theta2, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800))
    return torch.where(small, b_series, b_exact), torch.where(small, c_series, c_exact)


def _inverse_left_jacobian_coeff(theta2: torch.Tensor) -> torch.Tensor:
    """d = (1 - (t/2) cot(t/2)) / t^2 of V^-1 = I - W/2 + d W^2 (finite for t in [0, pi])."""
    small, theta = _split(theta2)
    half = 0.5 * theta
    d_exact = (1.0 - half * torch.cos(half) / torch.sin(half)) / (theta * theta)
    d_series = _series(theta2, (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160))
    return torch.where(small, d_series, d_exact)


def exp(xi: torch.Tensor) -> torch.Tensor:
    """SE(3) exponential of a twist xi = (omega, v), rotation first.

    exp(xi) = [R(omega) | V(omega) v] with V = I + (1 - cos t)/t^2 W + (t - sin t)/t^3 W^2,
    W = hat(omega), t = |omega|. Small angles use Taylor series, so values and gradients are exact
    and finite at omega = 0 (where exp(xi) = [I | v]).

    Args:
        xi: ``[..., 6]`` twists (omega_x, omega_y, omega_z, v_x, v_y, v_z).

    Returns:
        ``[..., 4, 4]`` rigid transforms.

    Example:
        >>> exp(torch.tensor([0.0, 0.0, 0.0, 1.0, 2.0, 3.0]))[:3, 3]
        tensor([1., 2., 3.])
    """
    check_shape(xi, ["*", 6], "xi")
    omega, v = xi[..., :3], xi[..., 3:]
    w = hat(omega)
    b, c = _left_jacobian_coeffs((omega * omega).sum(-1))
    wv = (w @ v.unsqueeze(-1)).squeeze(-1)
    wwv = (w @ wv.unsqueeze(-1)).squeeze(-1)
    t = v + b.unsqueeze(-1) * wv + c.unsqueeze(-1) * wwv
    return _assemble(axis_angle_to_rotation_matrix(omega), t)


def log(T: torch.Tensor) -> torch.Tensor:
    """SE(3) logarithm: the twist xi = (omega, v), rotation first, with |omega| in [0, pi].

    The inverse of :func:`exp` for rotation angles below pi; at exactly pi the sign of omega is
    arbitrary (both give the same transform).

    Args:
        T: ``[..., 4, 4]`` rigid transforms.

    Returns:
        ``[..., 6]`` twists (omega, v).

    Example:
        >>> xi = torch.tensor([0.3, -0.2, 0.1, 1.0, 2.0, 3.0])
        >>> torch.allclose(log(exp(xi)), xi, atol=1e-5)
        True
    """
    check_shape(T, ["*", 4, 4], "T")
    omega = rotation_matrix_to_axis_angle(T[..., :3, :3])
    w = hat(omega)
    d = _inverse_left_jacobian_coeff((omega * omega).sum(-1))
    t = T[..., :3, 3]
    wt = (w @ t.unsqueeze(-1)).squeeze(-1)
    wwt = (w @ wt.unsqueeze(-1)).squeeze(-1)
    v = t - 0.5 * wt + d.unsqueeze(-1) * wwt
    return torch.cat([omega, v], dim=-1)


def rotation_angle(T: torch.Tensor) -> torch.Tensor:
    """Rotation angle of a transform (or of a 3x3 rotation), in radians, in [0, pi].

    Uses atan2(|vee(R - R^T)| / 2, (trace R - 1) / 2), accurate at small angles and near pi, unlike
    arccos of the trace alone.

    Args:
        T: ``[..., 4, 4]`` transforms or ``[..., 3, 3]`` rotations.

    Returns:
        ``[...]`` angles.

    Example:
        >>> float(rotation_angle(from_vec(torch.tensor([0.0, 0.5, 0.0, 1.0, 0.0, 0.0]))))
        0.5
    """
    if not isinstance(T, torch.Tensor) or T.ndim < 2 or tuple(T.shape[-2:]) not in ((4, 4), (3, 3)):
        check_shape(T, ["*", 4, 4], "T")
    r = T[..., :3, :3]
    skew = torch.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    sin2 = (skew * skew).sum(-1)
    nonzero = sin2 > 0
    # sqrt is differentiated only where its argument is positive (no inf * 0 at the identity).
    safe = torch.where(nonzero, sin2, torch.ones_like(sin2))
    sin = 0.5 * torch.where(nonzero, torch.sqrt(safe), torch.zeros_like(sin2))
    cos = 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0)
    return torch.atan2(sin, cos)
