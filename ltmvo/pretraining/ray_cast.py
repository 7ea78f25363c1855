"""Exact ray casting against planes, boxes, spheres and vertical cylinders, vectorised over rays.

The geometry of :mod:`~ltmvo.pretraining.primitive_scenes`. Every ray starts at the camera centre,
the origin; its direction ``d`` ``[N, 3]`` has camera-z component 1 before the camera's rotation,
so the ray parameter ``t`` of a hit is the hit's camera-z depth. Frames: x right, y down, z
forward (OpenCV's), in the world frame whose y axis points down along gravity.

:func:`distance` gives each ray's first hit on a primitive (its depth ``t``), cheaply, for every
ray; :func:`surface` gives the normal and the surface coordinates (where a texture is placed) at
the hits a scene keeps. Written by hand because kornia and
OpenCV cast no rays; cv2 has no scene geometry and kornia's ray helpers only build rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Plane", "Box", "Sphere", "Cylinder", "Primitive", "distance", "surface"]

_EPS = 1e-6


@dataclass(frozen=True)
class Plane:
    """The plane ``normal . p = offset`` (``normal`` a unit vector), seen from either side."""

    normal: tuple[float, float, float]
    offset: float


@dataclass(frozen=True)
class Box:
    """A box of half-extents ``half`` (x, y, z) about ``centre``, turned by ``yaw`` radians about y."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float


@dataclass(frozen=True)
class Sphere:
    """A sphere of ``radius`` about ``centre``."""

    centre: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder of ``radius`` about the axis through (x, z), from ``top`` to ``bottom`` in y
    (``top < bottom``: y points down); its caps are not drawn."""

    x: float
    z: float
    radius: float
    top: float
    bottom: float


Primitive = Plane | Box | Sphere | Cylinder


def _yaw(angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` about the y axis (local -> world)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _tangents(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors that span the plane orthogonal to the unit ``normal`` ``[3]``."""
    helper = np.array([0.0, 1.0, 0.0]) if abs(normal[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    first = np.cross(normal, helper)
    first /= np.linalg.norm(first)
    return first, np.cross(normal, first)


def _plane_t(plane: Plane, d: np.ndarray) -> np.ndarray:
    along = d @ np.asarray(plane.normal, dtype=d.dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = plane.offset / along
    return np.where((np.abs(along) > _EPS) & (t > _EPS), t, np.inf)


def _plane_surface(plane: Plane, p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.asarray(plane.normal, dtype=np.float64)
    facing = np.where((d @ n)[:, None] > 0, -n, n)  # the side the camera sees
    first, second = _tangents(n)
    return facing, np.stack([p @ first, p @ second], axis=1)


def _box_slabs(box: Box, d: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    """Per box axis, the ray parameters of the near and far slab planes (two lists of three ``[N]``),
    the camera in box coordinates ``[3]`` and the ray directions in box coordinates ``[N, 3]``."""
    rotation = _yaw(box.yaw).astype(d.dtype)
    origin = rotation.T @ -np.asarray(box.centre, dtype=d.dtype)
    local = d @ rotation  # each row R^T d
    near, far = [], []
    for axis in range(3):  # one axis at a time: reductions over a length-3 axis are slow in numpy
        column = local[:, axis]
        inverse = 1.0 / np.where(np.abs(column) > _EPS, column, _EPS)
        low = (-box.half[axis] - origin[axis]) * inverse
        high = (box.half[axis] - origin[axis]) * inverse
        near.append(np.minimum(low, high))
        far.append(np.maximum(low, high))
    return near, far, origin, local


def _box_t(box: Box, d: np.ndarray) -> np.ndarray:
    near, far, _, _ = _box_slabs(box, d)
    t_near = np.maximum(np.maximum(near[0], near[1]), near[2])
    t_far = np.minimum(np.minimum(far[0], far[1]), far[2])
    return np.where((t_far >= t_near) & (t_near > _EPS), t_near, np.inf)


def _box_surface(box: Box, t: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    near, _, origin, local = _box_slabs(box, d)
    axis = np.stack(near, axis=1).argmax(axis=1)
    rows = np.arange(len(d))
    local_normal = np.zeros((len(d), 3))
    local_normal[rows, axis] = -np.sign(local[rows, axis])
    p = origin + t[:, None] * local
    # the face's coordinates: the two axes along it (y second on the walls, so that texture rows stay level)
    surface = np.stack([p[rows, np.where(axis == 0, 2, 0)], p[rows, np.where(axis == 1, 2, 1)]], axis=1)
    return local_normal @ _yaw(box.yaw).T, surface


def _sphere_t(sphere: Sphere, d: np.ndarray) -> np.ndarray:
    c = np.asarray(sphere.centre, dtype=d.dtype)
    a = np.einsum("ij,ij->i", d, d)
    b = d @ c
    disc = b * b - a * (c @ c - sphere.radius**2)
    t = (b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc > 0) & (t > _EPS), t, np.inf)


def _sphere_surface(sphere: Sphere, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    normal = (p - np.asarray(sphere.centre)) / sphere.radius
    longitude = np.arctan2(normal[:, 0], normal[:, 2])
    latitude = np.arcsin(np.clip(normal[:, 1], -1.0, 1.0))
    return normal, sphere.radius * np.stack([longitude, latitude], axis=1)


def _cylinder_t(cylinder: Cylinder, d: np.ndarray) -> np.ndarray:
    cx, cz = cylinder.x, cylinder.z
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = d[:, 0] * cx + d[:, 2] * cz
    disc = b * b - a * (cx * cx + cz * cz - cylinder.radius**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (b - np.sqrt(np.maximum(disc, 0.0))) / a
    y = t * d[:, 1]
    inside = (disc > 0) & (a > _EPS) & (t > _EPS) & (y >= cylinder.top) & (y <= cylinder.bottom)
    return np.where(inside, t, np.inf)


def _cylinder_surface(cylinder: Cylinder, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nx, nz = (p[:, 0] - cylinder.x) / cylinder.radius, (p[:, 2] - cylinder.z) / cylinder.radius
    normal = np.stack([nx, np.zeros_like(nx), nz], axis=1)
    return normal, np.stack([cylinder.radius * np.arctan2(nx, nz), p[:, 1]], axis=1)


def distance(primitive: Primitive, d: np.ndarray) -> np.ndarray:
    """``t`` ``[N]``: the camera-z depth at which rays ``d`` ``[N, 3]`` from the origin (outside the
    primitive) first meet ``primitive`` (``inf``: never, or only behind the camera)."""
    if isinstance(primitive, Plane):
        return _plane_t(primitive, d)
    if isinstance(primitive, Box):
        return _box_t(primitive, d)
    if isinstance(primitive, Sphere):
        return _sphere_t(primitive, d)
    if isinstance(primitive, Cylinder):
        return _cylinder_t(primitive, d)
    raise TypeError(f"primitive: expected a Plane, Box, Sphere or Cylinder, got {type(primitive).__name__}")


def surface(primitive: Primitive, d: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At the hits ``t d`` (``t`` from :func:`distance`, finite): ``(unit normal [N, 3] facing the
    camera, surface coordinates [N, 2] in world units)``."""
    d64, t64 = d.astype(np.float64), t.astype(np.float64)
    p = t64[:, None] * d64
    if isinstance(primitive, Plane):
        return _plane_surface(primitive, p, d64)
    if isinstance(primitive, Box):
        return _box_surface(primitive, t64, d64)
    if isinstance(primitive, Sphere):
        return _sphere_surface(primitive, p)
    if isinstance(primitive, Cylinder):
        return _cylinder_surface(primitive, p)
    raise TypeError(f"primitive: expected a Plane, Box, Sphere or Cylinder, got {type(primitive).__name__}")
