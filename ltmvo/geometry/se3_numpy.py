"""SE(3) on single float64 numpy transforms, for per-frame pose arithmetic on the host.

The same conventions as :mod:`ltmvo.geometry.se3` (a 6-vector is (rx, ry, rz, tx, ty, tz), an
axis-angle rotation in radians then a translation; T_{a->b} maps camera-a points into camera b),
for one ``[6]`` vector or ``[4, 4]`` matrix at a time. A streaming agent composes one pose per frame;
done with :mod:`~ltmvo.geometry.se3` on tensors, the axis-angle conversions alone dispatch about a
hundred tiny tensor ops per frame (1 ms on a CPU, a hundred kernel launches on a GPU), here a few
microseconds of numpy. OpenCV's ``Rodrigues`` is not used: it returns zero for every rotation under
1e-5 rad, the size of a frame-to-frame rotation of a nearly still camera.
"""

from __future__ import annotations

import numpy as np

from ltmvo.errors import ShapeError

__all__ = ["from_vec", "inverse", "rigid_inverse", "to_vec"]

# below this angle (rad) the Taylor series of sin(x)/x and (1 - cos x)/x^2 are exact in float64
_SMALL_ANGLE = 1e-4


def _as_float64(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)  # a float32 network output is widened, never narrowed
    if array.shape != shape:
        raise ShapeError(f"{name}: expected shape {list(shape)}, got {list(array.shape)}")
    return array


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def from_vec(v: np.ndarray) -> np.ndarray:
    """``[6]`` (axis-angle, translation) -> float64 ``[4, 4]`` ``[R(r) | t]`` (Rodrigues' formula).

    Example:
        >>> T = from_vec(np.array([0.0, 0.0, np.pi / 2, 1.0, 2.0, 3.0]))
        >>> np.round(T[:3, :3] @ [1.0, 0.0, 0.0], 12).tolist(), T[:3, 3].tolist()
        ([0.0, 1.0, 0.0], [1.0, 2.0, 3.0])
    """
    v = _as_float64(v, (6,), "v")
    r = v[:3]
    theta2 = float(r @ r)
    if theta2 < _SMALL_ANGLE**2:
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
    K = _hat(r)
    T = np.eye(4)
    T[:3, :3] += a * K + b * (K @ K)
    T[:3, 3] = v[3:]
    return T


def to_vec(T: np.ndarray) -> np.ndarray:
    """float64 ``[4, 4]`` rigid transform -> ``[6]`` (axis-angle, translation); inverts :func:`from_vec`.

    The angle is in [0, pi], as :func:`ltmvo.geometry.se3.to_vec` gives it; at exactly pi the sign
    of the axis is arbitrary.

    Example:
        >>> v = np.array([0.1, -0.2, 0.3, 1.0, 2.0, 3.0])
        >>> bool(np.allclose(to_vec(from_vec(v)), v, atol=1e-12))
        True
    """
    T = _as_float64(T, (4, 4), "T")
    R = T[:3, :3]
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(theta) * axis
    sin, cos = float(np.linalg.norm(w)), 0.5 * (float(np.trace(R)) - 1.0)
    theta = np.arctan2(sin, cos)  # accurate at every angle, unlike arccos near 0 and pi
    if cos >= 0.0:
        r = w if sin == 0.0 else w * (theta / sin)
    else:
        # near pi, sin(theta) * axis vanishes; the symmetric part (R + R^T)/2 - cos I = (1 - cos) a a^T
        # gives the axis up to sign, read from its largest column; the sign is w's
        B = 0.5 * (R + R.T) - cos * np.eye(3)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300) * (1.0 - cos))
        r = theta * (axis if axis @ w >= 0.0 else -axis)
    return np.concatenate([r, T[:3, 3]])


def inverse(T: np.ndarray) -> np.ndarray:
    """float64 ``[4, 4]`` T^{-1} = ``[R^T | -R^T t]`` of a rigid transform."""
    return rigid_inverse(_as_float64(T, (4, 4), "T"))


def rigid_inverse(poses: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``[..., 4, 4]``: [R^T | -R^T t] (in the input's dtype)."""
    rot_t = np.swapaxes(poses[..., :3, :3], -1, -2)
    out = np.zeros_like(poses)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ poses[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out
