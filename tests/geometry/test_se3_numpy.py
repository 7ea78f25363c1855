"""ltmvo.geometry.se3_numpy: the host-side twin of se3, checked against it and against scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ltmvo.errors import ShapeError
from ltmvo.geometry import se3, se3_numpy

# 0, below and around the small-angle switch (1e-4), ordinary angles, and up to pi
angles = st.one_of(
    st.sampled_from([0.0, 1e-300, 1e-12, 1e-7, 9.99e-5, 1.001e-4, 0.5, math.pi / 2, math.pi - 1e-9, math.pi]),
    st.floats(0.0, math.pi),
)
axes = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda a: sum(x * x for x in a) > 1e-4)
coords = st.tuples(*[st.floats(-10.0, 10.0)] * 3)


@st.composite
def six_vectors(draw) -> np.ndarray:
    axis = np.array(draw(axes))
    return np.concatenate([axis / np.linalg.norm(axis) * draw(angles), draw(coords)])


@given(v=six_vectors())
def test_from_vec_matches_the_tensor_version_and_scipy(v):
    T = se3_numpy.from_vec(v)
    assert T.shape == (4, 4) and T.dtype == np.float64
    np.testing.assert_allclose(T, se3.from_vec(torch.from_numpy(v)).numpy(), atol=1e-12, rtol=0)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(v[:3]).as_matrix(), atol=1e-12, rtol=0)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


@given(v=six_vectors())
def test_to_vec_inverts_from_vec_at_every_angle(v):
    out = se3_numpy.to_vec(se3_numpy.from_vec(v))
    angle = np.linalg.norm(v[:3])
    if angle > math.pi - 1e-6:  # at pi, r and -r are the same rotation
        np.testing.assert_allclose(se3_numpy.from_vec(out), se3_numpy.from_vec(v), atol=1e-9, rtol=0)
    else:  # relative accuracy even for tiny rotations (OpenCV's Rodrigues returns 0 below 1e-5 rad)
        np.testing.assert_allclose(out[:3], v[:3], atol=1e-12 + 1e-9 * angle, rtol=1e-9)
        np.testing.assert_allclose(out[3:], v[3:], atol=0, rtol=0)


@given(v=six_vectors())
def test_to_vec_matches_the_tensor_version(v):
    T = se3_numpy.from_vec(v)
    ours, theirs = se3_numpy.to_vec(T), se3.to_vec(torch.from_numpy(T)).numpy()
    if np.linalg.norm(v[:3]) < math.pi - 1e-6:
        np.testing.assert_allclose(ours, theirs, atol=1e-10, rtol=0)
    assert 0.0 <= np.linalg.norm(ours[:3]) <= math.pi + 1e-12


def test_a_rotation_of_a_micro_radian_is_kept():
    v = np.array([1e-6, -2e-6, 3e-7, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(se3_numpy.to_vec(se3_numpy.from_vec(v)), v, rtol=1e-9, atol=0)


@given(v=six_vectors())
def test_inverse_is_a_two_sided_inverse(v):
    T = se3_numpy.from_vec(v)
    T_inv = se3_numpy.inverse(T)
    np.testing.assert_allclose(T_inv @ T, np.eye(4), atol=1e-12, rtol=0)
    np.testing.assert_allclose(T @ T_inv, np.eye(4), atol=1e-12, rtol=0)


def test_float32_input_is_widened_to_float64():
    v = np.array([0.1, 0.2, 0.3, 1.0, 2.0, 3.0], dtype=np.float32)
    assert se3_numpy.from_vec(v).dtype == np.float64
    assert se3_numpy.to_vec(se3_numpy.from_vec(v).astype(np.float32)).dtype == np.float64


@pytest.mark.parametrize(
    ("fn", "arg", "name"),
    [
        (se3_numpy.from_vec, np.zeros(5), "v"),
        (se3_numpy.to_vec, np.zeros((3, 4)), "T"),
        (se3_numpy.inverse, np.zeros((2, 4, 4)), "T"),
    ],
)
def test_bad_shapes_raise_shape_error_naming_the_argument(fn, arg, name):
    with pytest.raises(ShapeError, match=rf"^{name}: expected shape"):
        fn(arg)
