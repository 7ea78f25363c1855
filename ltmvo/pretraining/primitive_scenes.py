"""Primitive scenes: single images with exact depth, generated in-process, to pretrain DEnc.

The procedural stand-in for the ImageNet start of the paper's depth encoder: a generic world of
textured primitives, ray cast exactly (:mod:`~ltmvo.pretraining.ray_cast`), so that every pixel's
camera-z depth is known. It is not the benchmark's street renderer (:mod:`envs.sources.synthetic`):
no path, no street, other textures, other cameras. One image is drawn as follows (lengths in
metres-like units; the depth targets are normalised per image, so only ratios matter):

- **camera**: at the origin, height above the ground uniform in [1, 2.5]; pitch N(0, 4 deg), roll
  N(0, 3 deg); focal length f_x log-uniform in [0.4, 1.0] W, f_y = a f_x with the pixel aspect a
  log-uniform in [0.7, 2.2] (resized frames have non-square pixels), principal point within 5 % of
  the centre;
- **layout**, one of: *open* (p = 0.4): a ground plane and objects scattered on it; *rows*
  (p = 0.35): rows of blocks 3-25 high on one or both sides, at 2-12 from the camera's axis,
  turned up to 30 deg, with gaps, and objects between them; *room* (p = 0.25): a floor, a ceiling
  2.5-6 above it, and walls 2-10 to the sides and 6-40 ahead, turned up to 45 deg;
- **objects**: 2-10 boxes (sides log-uniform in [0.3, 6], standing on the ground, any yaw, 20 %
  lifted up to 2), 0-3 spheres (radius log-uniform in [0.2, 2.5], 30 % lifted up to 1.5), 0-6
  poles (vertical cylinders, radius log-uniform in [0.04, 0.5], reaching 1-10 above the camera),
  each placed at a depth log-uniform in [1.5, 60] and a lateral position within the field of view
  and 30 % beyond;
- **surfaces**: each primitive takes a tile of the band-limited noise bank
  (:mod:`~ltmvo.pretraining.textures`) at 4-64 texels per unit, a random colour mix (base colour
  and amplitude), and Lambertian shading under a sun 15-75 deg above the horizon with ambient light
  0.3-0.7; textures are mip-mapped by the footprint of a pixel, and each pixel averages 2 x 2 rays;
- **sky**: where no ray hits within 200 units (``valid`` False), a bright vertical gradient;
- **camera response** (``augment``): FlyingChairs' photometric change
  (:class:`~ltmvo.pretraining.photometric.Photometric`), grey with p = 0.3, and a horizontal flip
  with p = 0.5.

Conventions:
    image ``[3, H, W]`` float32 in [0, 1]; depth ``[1, H, W]`` float32, the camera-z depth of the
    ray through each pixel's centre (0 where not ``valid``); valid ``[1, H, W]`` bool.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import cv2
import numpy as np
import torch

from ltmvo.pretraining.arguments import check_index, check_integers, check_split
from ltmvo.pretraining.photometric import Photometric
from ltmvo.pretraining.ray_cast import Box, Cylinder, Plane, Primitive, Sphere, distance, surface
from ltmvo.pretraining.textures import texture_bank, tile_size

__all__ = [
    "GENERATOR_VERSION",
    "MAX_DEPTH",
    "DepthSample",
    "Camera",
    "PrimitiveScenes",
    "camera_response",
    "render_scene",
    "sample_primitives",
]

GENERATOR_VERSION = 1
"""Changes whenever the same seed and index would give a different image (caches key on it)."""

MAX_DEPTH = 200.0
"""Hits beyond this distance are sky: no depth."""

Split = Literal["train", "held_out"]
_SPLITS = {"train": 0, "held_out": 1}
_SUPERSAMPLE = 2


class DepthSample(NamedTuple):
    """An image and its exact depth.

    Attributes:
        image: ``[3, H, W]`` (or ``[B, 3, H, W]``) float32 in [0, 1].
        depth: ``[1, H, W]`` (or ``[B, 1, H, W]``) float32 camera-z depth, 0 where not valid.
        valid: ``[1, H, W]`` (or ``[B, 1, H, W]``) bool: a surface within :data:`MAX_DEPTH`.
    """

    image: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor


class Camera(NamedTuple):
    """A pinhole camera at the origin.

    Attributes:
        K: ``[3, 3]`` intrinsics of the output image (pixel centres at integers).
        rotation: ``[3, 3]`` camera -> world (y down along gravity).
        height: the camera's height above the ground plane.
    """

    K: np.ndarray
    rotation: np.ndarray
    height: float


def _log_uniform(rng: np.random.Generator, low: float, high: float, n: int | None = None) -> np.ndarray | float:
    return np.exp(rng.uniform(np.log(low), np.log(high), n))


def sample_camera(rng: np.random.Generator, height: int, width: int) -> Camera:
    """A random camera for ``height`` x ``width`` images (the ranges of the module docstring)."""
    fx = float(_log_uniform(rng, 0.4, 1.0)) * width
    fy = fx * float(_log_uniform(rng, 0.7, 2.2))
    cx = (width - 1) / 2 + rng.uniform(-0.05, 0.05) * width
    cy = (height - 1) / 2 + rng.uniform(-0.05, 0.05) * height
    pitch, roll = np.radians(rng.normal(0.0, 4.0)), np.radians(rng.normal(0.0, 3.0))
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    about_x = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    about_z = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Camera(K, about_x @ about_z, float(rng.uniform(1.0, 2.5)))


def _clear_of_camera(primitive: Primitive, margin: float = 0.5) -> bool:
    """Whether the camera (the origin) lies outside ``primitive`` by at least ``margin``."""
    if isinstance(primitive, Box):
        c, s = np.cos(primitive.yaw), np.sin(primitive.yaw)
        x, y, z = -np.asarray(primitive.centre)
        local = np.array([c * x - s * z, y, s * x + c * z])
        return bool(np.any(np.abs(local) > np.asarray(primitive.half) + margin))
    if isinstance(primitive, Sphere):
        return bool(np.linalg.norm(primitive.centre) > primitive.radius + margin)
    if isinstance(primitive, Cylinder):
        return bool(np.hypot(primitive.x, primitive.z) > primitive.radius + margin)
    return True


def _objects(rng: np.random.Generator, ground: float, spread: float) -> list[Primitive]:
    """Boxes, spheres and poles on the ground plane ``y = ground``, ``spread`` the lateral reach per unit depth."""
    objects: list[Primitive] = []
    counts = rng.integers(2, 11), rng.integers(0, 4), rng.integers(0, 7)

    def place() -> tuple[float, float]:
        z = float(_log_uniform(rng, 1.5, 60.0))
        return float(rng.uniform(-1.3, 1.3) * spread * z), z

    for _ in range(counts[0]):
        x, z = place()
        half = _log_uniform(rng, 0.3, 6.0, 3) / 2
        lift = rng.uniform(0.0, 2.0) if rng.random() < 0.2 else 0.0
        objects.append(Box((x, ground - lift - half[1], z), tuple(half), float(rng.uniform(0, np.pi))))
    for _ in range(counts[1]):
        x, z = place()
        radius = float(_log_uniform(rng, 0.2, 2.5))
        objects.append(Sphere((x, ground - radius - (rng.uniform(0, 1.5) if rng.random() < 0.3 else 0.0), z), radius))
    for _ in range(counts[2]):
        x, z = place()
        objects.append(Cylinder(x, z, float(_log_uniform(rng, 0.04, 0.5)), -float(rng.uniform(1.0, 10.0)), ground))
    return objects


def _rows(rng: np.random.Generator, ground: float) -> list[Primitive]:
    """Rows of blocks along a direction within 30 deg of the camera's, on one or both sides."""
    blocks: list[Primitive] = []
    heading = np.radians(rng.uniform(-30.0, 30.0))
    sides = [-1, 1] if rng.random() < 0.7 else [int(rng.choice([-1, 1]))]
    for side in sides:
        offset, along = float(rng.uniform(2.0, 12.0)), float(rng.uniform(-20.0, 0.0))
        while along < 120.0:
            length, height, thickness = rng.uniform(4.0, 30.0), rng.uniform(3.0, 25.0), rng.uniform(3.0, 15.0)
            if rng.random() > 0.15:  # a gap otherwise
                lateral = side * (offset + thickness / 2 + rng.uniform(0.0, 1.5))
                centre_along = along + length / 2
                x = lateral * np.cos(heading) + centre_along * np.sin(heading)
                z = -lateral * np.sin(heading) + centre_along * np.cos(heading)
                blocks.append(Box((x, ground - height / 2, z), (thickness / 2, height / 2, length / 2), heading))
            along += length + (rng.uniform(1.0, 10.0) if rng.random() < 0.3 else 0.0)
    return blocks


def _room(rng: np.random.Generator, ground: float) -> list[Primitive]:
    """A ceiling and walls to the sides and ahead, turned up to 45 deg."""
    yaw = np.radians(rng.uniform(-45.0, 45.0))
    c, s = np.cos(yaw), np.sin(yaw)
    right, ahead = np.array([c, 0.0, -s]), np.array([s, 0.0, c])
    planes = [Plane((0.0, 1.0, 0.0), ground - float(rng.uniform(2.5, 6.0)))]
    for direction, reach in ((right, (2.0, 10.0)), (-right, (2.0, 10.0)), (ahead, (6.0, 40.0))):
        planes.append(Plane(tuple(direction), float(rng.uniform(*reach))))
    return planes


def sample_primitives(rng: np.random.Generator, camera: Camera, width: int) -> list[Primitive]:
    """The primitives of one scene, in world coordinates (the camera at the origin), ground first."""
    ground = camera.height
    spread = 0.5 * width / camera.K[0, 0]  # tan of the half field of view
    layout = rng.choice(["open", "rows", "room"], p=[0.4, 0.35, 0.25])
    primitives: list[Primitive] = [Plane((0.0, 1.0, 0.0), ground)]
    if layout == "rows":
        primitives += _rows(rng, ground)
    elif layout == "room":
        primitives += _room(rng, ground)
    primitives += _objects(rng, ground, spread)
    return [p for p in primitives if _clear_of_camera(p)]


def _mipmaps(tile: np.ndarray) -> list[np.ndarray]:
    """Box-filtered levels of a periodic ``[T, T, C]`` tile (T a power of two), down to 1 x 1."""
    levels = [tile]
    while levels[-1].shape[0] > 1:
        side = levels[-1].shape[0] // 2
        levels.append(cv2.resize(levels[-1], (side, side), interpolation=cv2.INTER_AREA))
    return levels


def _sample_periodic(level: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples ``[N, C]`` of the periodic ``level`` ``[S, S, C]`` at texel coordinates ``uv`` ``[N, 2]``."""
    side = level.shape[0]
    base = np.floor(uv)
    frac = (uv - base)[..., None]
    i0 = base.astype(np.int64) % side
    i1 = (i0 + 1) % side
    top = level[i0[:, 1], i0[:, 0]] * (1 - frac[:, 0]) + level[i0[:, 1], i1[:, 0]] * frac[:, 0]
    bottom = level[i1[:, 1], i0[:, 0]] * (1 - frac[:, 0]) + level[i1[:, 1], i1[:, 0]] * frac[:, 0]
    return top * (1 - frac[:, 1]) + bottom * frac[:, 1]


def _textured(pyramid: list[np.ndarray], uv: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Trilinear samples ``[N, C]``: the mip levels about log2 ``footprint`` (texels per ray), blended."""
    level = np.clip(np.log2(np.maximum(footprint, 1e-9)), 0.0, len(pyramid) - 1.0)
    low = np.floor(level).astype(np.int64)
    blend = (level - low)[:, None]
    out = np.empty((len(uv), pyramid[0].shape[-1]), np.float64)
    for k in np.unique(low):
        rows = low == k
        fine = _sample_periodic(pyramid[k], uv[rows] / 2.0**k)
        coarse = _sample_periodic(pyramid[min(k + 1, len(pyramid) - 1)], uv[rows] / 2.0 ** min(k + 1, len(pyramid) - 1))
        out[rows] = fine * (1 - blend[rows]) + coarse * blend[rows]
    return out


def _rays(camera: Camera, height: int, width: int, scale: int) -> np.ndarray:
    """World directions ``[H s * W s, 3]`` of the rays through a ``scale`` x ``scale`` grid in each pixel
    (``scale`` 1: the pixel centres), camera-z component 1 before the rotation."""
    offsets = (np.arange(scale) + 0.5) / scale - 0.5
    v = (np.arange(height)[:, None] + offsets[None]).reshape(-1)
    u = (np.arange(width)[:, None] + offsets[None]).reshape(-1)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    K = camera.K
    d = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1).reshape(-1, 3)
    return (d @ camera.rotation.T).astype(np.float32)


def _nearest(primitives: list[Primitive], d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest hit along each ray within :data:`MAX_DEPTH`: ``(t [N] (inf: none), index [N] (-1: none))``."""
    t = np.full(len(d), np.inf, dtype=d.dtype)
    index = np.full(len(d), -1)
    for k, primitive in enumerate(primitives):
        hit = distance(primitive, d)
        closer = hit < t
        t[closer], index[closer] = hit[closer], k
    beyond = t > MAX_DEPTH
    t[beyond], index[beyond] = np.inf, -1
    return t, index


def render_scene(
    rng: np.random.Generator, pyramids: list[list[np.ndarray]], height: int, width: int
) -> tuple[np.ndarray, np.ndarray, Camera, list[Primitive]]:
    """Draw one scene: ``(image [H, W, 3] float32 unclipped, depth [H, W] float64 (0: sky), camera, primitives)``."""
    camera = sample_camera(rng, height, width)
    primitives = sample_primitives(rng, camera, width)
    depth, _ = _nearest(primitives, _rays(camera, height, width, 1))
    d = _rays(camera, height, width, _SUPERSAMPLE)
    t, index = _nearest(primitives, d)

    elevation = np.radians(rng.uniform(15.0, 75.0))
    azimuth = rng.uniform(0.0, 2 * np.pi)
    sun = np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])
    ambient = rng.uniform(0.3, 0.7)
    colours = np.empty((len(d), 3))
    length = np.linalg.norm(d, axis=1)
    unit = d / length[:, None]
    sky_top, sky_horizon = rng.uniform(0.6, 1.0, 3), rng.uniform(0.7, 1.0, 3)
    up = np.clip(-unit[:, 1], 0.0, 1.0)[:, None] ** 0.5
    colours[:] = sky_top * up + sky_horizon * (1 - up)
    pixel_angle = 1.0 / (_SUPERSAMPLE * np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    for k in np.unique(index[index >= 0]):
        rows = index == k
        normal, coordinates = surface(primitives[k], d[rows], t[rows])
        pyramid = pyramids[int(rng.integers(len(pyramids)))]
        density = float(_log_uniform(rng, 4.0, 64.0))
        angle = rng.uniform(0, 2 * np.pi)
        turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        uv = density * coordinates @ turn.T + rng.uniform(0, pyramid[0].shape[0], 2)
        cosine = np.abs(np.einsum("ij,ij->i", normal, unit[rows]))
        distance = t[rows] * length[rows]
        footprint = density * distance * pixel_angle / np.sqrt(np.maximum(cosine, 0.05))
        noise = _textured(pyramid, uv, footprint)
        amplitude = float(_log_uniform(rng, 0.05, 0.35))
        albedo = np.clip(rng.uniform(0.1, 0.9, 3) + amplitude * noise, 0.02, 1.0)
        light = ambient + (1 - ambient) * np.clip(normal @ sun, 0.0, None)
        colours[rows] = albedo * light[:, None]
    image = colours.reshape(height, _SUPERSAMPLE, width, _SUPERSAMPLE, 3).mean(axis=(1, 3))
    depth = np.where(np.isfinite(depth), depth, 0.0).reshape(height, width)
    return image.astype(np.float32), depth, camera, primitives


class PrimitiveScenes:
    """An indexable source of images with exact depth; image ``i`` is a function of (seed, split, i).

    Args:
        height: H in pixels (>= 8).
        width: W in pixels (>= 8).
        seed: non-negative integer; it also draws the texture bank.
        split: ``"train"`` or ``"held_out"``: disjoint streams (and texture banks) for the same seed.
        augment: apply the camera response changes (photometric change, grey, flip).
        textures: tiles in the texture bank.
        length: ``len(self)``.

    Example:
        >>> sample = PrimitiveScenes(64, 128)[0]
        >>> sample.image.shape, sample.depth.shape, sample.valid.dtype
        (torch.Size([3, 64, 128]), torch.Size([1, 64, 128]), torch.bool)
    """

    def __init__(
        self,
        height: int,
        width: int,
        *,
        seed: int = 0,
        split: Split = "train",
        augment: bool = True,
        textures: int = 32,
        length: int = 1_000_000,
    ) -> None:
        sizes = (("height", height, 8), ("width", width, 8), ("textures", textures, 1), ("length", length, 1))
        check_integers((*sizes, ("seed", seed, 0)))
        check_split(split, _SPLITS)
        self.height, self.width = int(height), int(width)
        self.seed, self.split, self.augment, self.length = int(seed), split, bool(augment), int(length)
        bank = texture_bank(
            textures, tile_size(self.height, self.width), np.random.default_rng([self.seed, 2, _SPLITS[split]])
        )
        self._pyramids = [_mipmaps(tile[..., :3]) for tile in bank]

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> DepthSample:
        sample = self.batch([index])
        return DepthSample(*(x[0] for x in sample))

    def batch(self, indices: Sequence[int]) -> DepthSample:
        """Images ``indices`` stacked: ``image`` ``[B, 3, H, W]`` etc., each as ``self[i]``."""
        if len(indices) == 0:
            raise ValueError("indices: expected at least one index")
        images = np.empty((len(indices), self.height, self.width, 3), np.float32)
        depths = np.empty((len(indices), self.height, self.width), np.float32)
        for k, index in enumerate(indices):
            images[k], depths[k] = self._draw(check_index(index, self.length))
        image = torch.from_numpy(images).permute(0, 3, 1, 2).contiguous()
        depth = torch.from_numpy(depths)[:, None]
        return DepthSample(image, depth, depth > 0)

    def _draw(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.seed, 2, _SPLITS[self.split], index])
        image, depth, _, _ = render_scene(rng, self._pyramids, self.height, self.width)
        np.clip(image, 0.0, 1.0, out=image)
        return camera_response(rng, image, depth) if self.augment else (image, depth)


def camera_response(rng: np.random.Generator, image: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A random change of one image as another camera would see it: FlyingChairs' photometric change
    with sensor noise, grey with p = 0.3, a horizontal flip (of the depth too) with p = 0.5.

    Args:
        rng: the random source.
        image: ``[H, W, 3]`` float32 in [0, 1] (not changed).
        depth: ``[H, W]``.

    Returns:
        the new ``(image, depth)``.
    """
    image = image.copy()
    Photometric.sample(rng).apply(image[None], rng.standard_normal((1, *image.shape), dtype=np.float32))
    if rng.random() < 0.3:
        image[:] = image.mean(axis=-1, keepdims=True)
    if rng.random() < 0.5:
        image, depth = image[:, ::-1], depth[:, ::-1]
    return np.ascontiguousarray(image), np.ascontiguousarray(depth)
