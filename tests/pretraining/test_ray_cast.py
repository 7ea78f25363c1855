"""Ray casting against the primitives: hits lie on the surface, at the depth of the point aimed at."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ltmvo.pretraining.ray_cast import Box, Cylinder, Plane, Sphere, distance, surface

finite = st.floats(-1.0, 1.0, allow_nan=False)


def _rays_through(points: np.ndarray) -> np.ndarray:
    """Directions with camera-z 1 through ``points`` ``[N, 3]`` (z > 0)."""
    return points / points[:, 2:3]


@settings(max_examples=60, deadline=None)
@given(finite, finite, finite, st.floats(0.2, 3.0), st.floats(0.2, 3.0), st.floats(0.2, 3.0), st.floats(0, 3.1))
def test_a_ray_aimed_at_a_point_on_a_box_face_hits_it_at_its_depth(u, v, face, hx, hy, hz, yaw):
    box = Box((0.3, -0.2, 8.0), (hx, hy, hz), yaw)
    # the point on the face of the box's local -z side (which faces the camera for small yaw) ...
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    normals = rotation @ np.eye(3)
    centre = np.asarray(box.centre)
    # the face whose outward normal points most towards the camera
    toward = -centre / np.linalg.norm(centre)
    scores = np.concatenate([normals.T @ toward, -(normals.T @ toward)])
    k = int(np.argmax(scores))
    axis, sign = k % 3, 1.0 if k < 3 else -1.0
    local = np.array([u * hx, v * hy, face * hz]) * 0.98
    local[axis] = sign * (hx, hy, hz)[axis]
    point = centre + rotation @ local
    d = _rays_through(point[None])
    t = distance(box, d)
    assert t[0] == pytest.approx(point[2], rel=1e-5)
    normal, _ = surface(box, d, t)
    assert normal[0] @ (sign * normals[:, axis]) == pytest.approx(1.0, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(0.3, 4.0))
def test_sphere_hits_lie_on_the_sphere_and_face_the_camera(a, b, radius):
    sphere = Sphere((a, b, 10.0), radius)
    d = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, 9), np.linspace(-0.5, 0.5, 9)), -1).reshape(-1, 2)
    d = np.concatenate([d, np.ones((len(d), 1))], axis=1)
    t = distance(sphere, d)
    hit = np.isfinite(t)
    p = t[hit, None] * d[hit]
    assert np.allclose(np.linalg.norm(p - sphere.centre, axis=1), radius, atol=1e-6)
    normal, _ = surface(sphere, d[hit], t[hit])
    assert (np.einsum("ij,ij->i", normal, d[hit]) <= 1e-9).all()  # the near side
    # a ray that passes 2 units beside the sphere misses it
    miss = distance(sphere, np.array([[(a + radius + 2.0) / 10.0, b / 10.0, 1.0]]))
    assert np.isinf(miss).all()


def test_a_plane_is_hit_at_the_depth_of_its_points_and_not_behind_the_camera():
    ground = Plane((0.0, 1.0, 0.0), 1.5)
    d = np.array([[0.1, 0.25, 1.0], [0.0, -0.2, 1.0], [0.3, 0.0, 1.0]])
    t = distance(ground, d)
    assert t[0] == pytest.approx(1.5 / 0.25) and np.isinf(t[1]) and np.isinf(t[2])
    normal, coordinates = surface(ground, d[:1], t[:1])
    assert np.allclose(normal, [[0.0, -1.0, 0.0]])  # the side the camera sees
    assert coordinates.shape == (1, 2)


def test_a_cylinder_is_hit_on_its_side_between_its_ends_only():
    pole = Cylinder(0.0, 10.0, 0.5, -2.0, 1.5)
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.1, 1.0], [0.0, -0.3, 1.0], [0.2, 0.0, 1.0]])
    t = distance(pole, d)
    assert t[0] == pytest.approx(9.5)
    assert t[1] == pytest.approx(9.5)  # y = 0.95, above the bottom at 1.5
    assert np.isinf(t[2])  # y = -2.85 at the side: above the top
    assert np.isinf(t[3])  # passes 2 m to the side
    normal, _ = surface(pole, d[:1], t[:1])
    assert np.allclose(normal, [[0.0, 0.0, -1.0]])


def test_an_unknown_primitive_is_named():
    with pytest.raises(TypeError, match="got str"):
        distance("box", np.ones((1, 3)))
