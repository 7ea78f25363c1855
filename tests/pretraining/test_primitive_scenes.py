"""Primitive scenes: the depth of every pixel is exact, images are reproducible, splits differ."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ltmvo.pretraining.primitive_scenes import MAX_DEPTH, PrimitiveScenes, camera_response, render_scene
from ltmvo.pretraining.ray_cast import Box, Cylinder, Plane, Sphere
from ltmvo.pretraining.textures import texture_bank


def _signed_distance(primitive, p: np.ndarray) -> np.ndarray:
    """Signed distances ``[N]`` of points ``p`` ``[N, 3]`` to a primitive's surface (< 0 inside),
    written independently of the ray casting."""
    if isinstance(primitive, Plane):
        return np.abs(p @ np.asarray(primitive.normal) - primitive.offset)  # no inside
    if isinstance(primitive, Box):
        c, s = np.cos(primitive.yaw), np.sin(primitive.yaw)
        rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        q = np.abs((p - np.asarray(primitive.centre)) @ rotation) - np.asarray(primitive.half)
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    if isinstance(primitive, Sphere):
        return np.linalg.norm(p - np.asarray(primitive.centre), axis=1) - primitive.radius
    if isinstance(primitive, Cylinder):
        radial = np.hypot(p[:, 0] - primitive.x, p[:, 2] - primitive.z) - primitive.radius
        beyond = np.maximum(primitive.top - p[:, 1], p[:, 1] - primitive.bottom)
        return np.where(beyond > 0, np.maximum(np.abs(radial), beyond), radial)
    raise TypeError(type(primitive))


@pytest.mark.parametrize("seed", range(6))
def test_every_pixel_depth_lies_on_a_surface_with_nothing_nearer_along_its_ray(seed):
    rng = np.random.default_rng(seed)
    pyramids = [[tile[..., :3]] for tile in texture_bank(2, 128, np.random.default_rng(0))]
    image, depth, camera, primitives = render_scene(rng, pyramids, 32, 64)
    assert image.shape == (32, 64, 3) and depth.shape == (32, 64) and np.isfinite(image).all()
    v, u = np.nonzero(depth > 0)
    rays = np.linalg.solve(camera.K, np.stack([u, v, np.ones_like(u)]).astype(np.float64)).T
    points = (depth[v, u, None] * rays) @ camera.rotation.T  # world frame
    distances = np.stack([_signed_distance(p, points) for p in primitives])
    assert np.abs(distances).min(axis=0).max() < 1e-3 * depth.max()  # on a surface
    nearer = (0.99 * depth[v, u, None] * rays) @ camera.rotation.T
    inside_or_on = np.stack([_signed_distance(p, nearer) for p in primitives])
    assert (inside_or_on > 0).all()  # nothing in front of it
    # the pixels without depth see nothing within MAX_DEPTH
    v0, u0 = np.nonzero(depth == 0)
    far = (MAX_DEPTH * np.linalg.solve(camera.K, np.stack([u0, v0, np.ones_like(u0)]).astype(np.float64)).T) @ (
        camera.rotation.T
    )
    for p in primitives:
        if not isinstance(p, Plane):
            along = np.linspace(0.01, 1.0, 50)[:, None, None] * far[None]
            assert (_signed_distance(p, along.reshape(-1, 3)) > -1e-9).all()


def test_images_are_a_function_of_seed_split_and_index():
    a, b = PrimitiveScenes(32, 64, seed=1), PrimitiveScenes(32, 64, seed=1)
    first = a.batch([3, 4])
    assert torch.equal(first.image, b.batch([3, 4]).image)
    assert torch.equal(first.depth[0], b[3].depth)
    assert not torch.equal(first.image[0], first.image[1])
    held_out = PrimitiveScenes(32, 64, seed=1, split="held_out")[3]
    assert not torch.equal(held_out.image, first.image[0])
    assert first.image.shape == (2, 3, 32, 64) and first.valid.dtype == torch.bool
    assert 0.0 <= float(first.image.min()) and float(first.image.max()) <= 1.0
    assert torch.equal(first.valid, first.depth > 0)


def test_camera_response_flips_image_and_depth_together_and_keeps_the_depth():
    rng = np.random.default_rng(0)
    image = np.random.default_rng(1).random((8, 16, 3), dtype=np.float32)
    depth = np.arange(8 * 16, dtype=np.float64).reshape(8, 16) + 1.0
    seen = set()
    for _ in range(20):
        changed, new_depth = camera_response(rng, image, depth)
        flipped = np.array_equal(new_depth, depth[:, ::-1])
        assert flipped or np.array_equal(new_depth, depth)
        seen.add(flipped)
        assert changed.shape == image.shape and 0.0 <= changed.min() and changed.max() <= 1.0
    assert seen == {True, False}


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="height"):
        PrimitiveScenes(4, 64)
    with pytest.raises(ValueError, match="split"):
        PrimitiveScenes(32, 64, split="test")
    with pytest.raises(IndexError, match="index"):
        PrimitiveScenes(32, 64, length=2)[2]
