"""Random flying-shapes scenes: the layers of one pair and their motions.

The distributions are those :mod:`ltmvo.pretraining.flying_shapes` documents. Every random number
of a scene comes from the one generator passed in, drawn in a fixed order, so a scene is a
function of that generator's state.
"""

from __future__ import annotations

import cv2
import numpy as np

from ltmvo.pretraining.layers import Box, Layer
from ltmvo.pretraining.textures import MAX_TEXELS_PER_PIXEL

__all__ = ["sample_scene"]

_ELLIPSE = np.linspace(0, 2 * np.pi, 48, endpoint=False)  # an ellipse is drawn as a 48-gon
_SUBPIXEL_BITS = 4  # cv2.fillPoly's vertex precision: 1/16 texel


def sample_scene(
    rng: np.random.Generator, tiles: np.ndarray, height: int, width: int, shapes: tuple[int, int]
) -> list[Layer]:
    """The background and ``shapes[0]`` ... ``shapes[1]`` shapes of one pair, background first.

    Args:
        rng: the random source.
        tiles: ``[K, T, T, 4]`` texture bank (:func:`~ltmvo.pretraining.textures.texture_bank`).
        height: H of the frames.
        width: W of the frames.
        shapes: ``(min, max)`` number of shapes.

    Returns:
        the layers in depth order, sources already coloured.
    """
    h, w = height, width
    s, half = w / 128.0, w / 2.0  # displacements in pixels scale with the width
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    count = int(rng.integers(shapes[0], shapes[1] + 1))
    colours = _colours(rng, 1 + count)

    focus = centre + rng.uniform(-0.25, 0.25, 2) * (w, h)
    zoom = _log_uniform(rng, 0.3, 6.0, 1)[0] * s / half * (1.0 if rng.random() < 0.8 else -1.0)
    roll = rng.uniform(-1.0, 1.0) * s / half
    shift = _polar(rng, _log_uniform(rng, 0.4, 6.0, 1) * s)[0]
    motion = _about(focus[None], (1.0 + zoom) * _rotation(np.array([roll])), shift[None])[0]
    tile = cv2.transform(tiles[rng.integers(len(tiles))], colours[0])
    texels = _log_uniform(rng, 1.0, MAX_TEXELS_PER_PIXEL, 1)
    offset = rng.uniform(0, len(tile), (1, 2))
    linear = texels[:, None, None] * _rotation(rng.uniform(0, 2 * np.pi, 1))
    to_source = _about(centre[None], linear, offset - centre)[0]
    full = (0, 0, w, h)
    layers = [Layer(tile, True, (to_source, to_source @ np.linalg.inv(motion)), motion, (full, full))]
    if count == 0:
        return layers

    side = tiles.shape[1]
    major = rng.uniform(0.08, 0.35, count) * min(h, w)
    minor = major * rng.uniform(0.35, 1.0, count)
    shape_centres = rng.uniform(-0.1, 1.1, (count, 2)) * (w, h)
    # shape (unit-circle) coordinates -> pixel offsets from the centre
    extent = _rotation(rng.uniform(0, 2 * np.pi, count)) * np.stack([major, minor], axis=1)[:, None, :]
    texels = np.minimum(_log_uniform(rng, 1.0, MAX_TEXELS_PER_PIXEL, count), (side - 8) / (2 * major))
    linear = texels[:, None, None] * _rotation(rng.uniform(0, 2 * np.pi, count))  # pixels -> texels
    radius = major * texels + 2  # the outline's reach in the source, and a margin
    anchors = radius[:, None] + rng.random((count, 2)) * (side - 2 * radius)[:, None]
    corners = np.floor(anchors - radius[:, None]).astype(int)
    crop = np.ceil(2 * radius).astype(int) + 2
    tile_index = rng.integers(len(tiles), size=count)
    to_sources = _about(shape_centres, linear, anchors - corners - shape_centres)
    carried = shape_centres @ motion[:2, :2].T + motion[:2, 2]  # where the background takes them
    own_linear = np.exp(rng.uniform(-0.08, 0.08, count))[:, None, None] * _rotation(rng.uniform(-0.1, 0.1, count))
    own = _about(carried, own_linear, _polar(rng, _log_uniform(rng, 0.4, 8.0, count) * s))
    motions = own @ motion
    frame2_to_sources = to_sources @ np.linalg.inv(motions)
    boxes1 = _boxes(shape_centres, extent, h, w)
    moved_centres = np.einsum("nij,nj->ni", motions[:, :2, :2], shape_centres) + motions[:, :2, 2]
    boxes2 = _boxes(moved_centres, motions[:, :2, :2] @ extent, h, w)

    for k in range(count):
        (u0, v0), size = corners[k], crop[k]
        source = cv2.transform(tiles[tile_index[k], v0 : v0 + size, u0 : u0 + size], colours[1 + k])
        outline = _outline(rng) @ (linear[k] @ extent[k]).T + (anchors[k] - corners[k])
        source[..., 3] = _opacity(outline, source.shape[:2])
        layers.append(Layer(source, False, (to_sources[k], frame2_to_sources[k]), motions[k], (boxes1[k], boxes2[k])))
    return layers


def _boxes(centres: np.ndarray, extent: np.ndarray, h: int, w: int) -> list[Box | None]:
    """Pixel boxes around the ellipses ``centre + extent @ unit circle`` (``[n, 2]``, ``[n, 2, 2]``),
    with a margin for bilinear footprints, clipped to the image; ``None`` where empty."""
    reach = np.linalg.norm(extent, axis=2)  # half-widths along u and v
    low = np.maximum(np.floor(centres - reach).astype(int) - 1, 0)
    high = np.minimum(np.ceil(centres + reach).astype(int) + 2, (w, h))
    return [
        (int(a[0]), int(a[1]), int(b[0]), int(b[1])) if b[0] > a[0] and b[1] > a[1] else None
        for a, b in zip(low, high, strict=True)
    ]


def _outline(rng: np.random.Generator) -> np.ndarray:
    """``[n, 2]`` vertices in unit-circle coordinates, in angular order: an ellipse, a convex polygon
    inscribed in it, or a star-shaped polygon within it."""
    kind = rng.integers(3)
    if kind == 0:
        angles, radii = _ELLIPSE, 1.0
    elif kind == 1:
        angles, radii = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(3, 9))), 1.0
    else:
        n = rng.integers(5, 13)
        angles, radii = np.sort(rng.uniform(0, 2 * np.pi, n)), rng.uniform(0.4, 1.0, n)
    vertices = np.empty((len(angles), 2))
    vertices[:, 0] = np.cos(angles)
    vertices[:, 1] = np.sin(angles)
    return vertices * np.reshape(radii, (-1, 1))


def _opacity(polygon: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``[h, w]`` float32 coverage of ``polygon`` (``[n, 2]`` in texel coordinates), anti-aliased."""
    mask = np.zeros(shape, np.uint8)
    vertices = np.round(polygon * (1 << _SUBPIXEL_BITS)).astype(np.int32)
    cv2.fillPoly(mask, [vertices], 255, cv2.LINE_AA, _SUBPIXEL_BITS)
    return mask.astype(np.float32) * (1.0 / 255.0)


def _colours(rng: np.random.Generator, n: int) -> np.ndarray:
    """``[n, 4, 5]`` ``cv2.transform`` matrices: RGB = base + mixing @ noise, the opacity kept."""
    amplitude = _log_uniform(rng, 0.1, 0.4, n)[:, None, None]
    own = rng.uniform(0.0, 1.0, n)[:, None, None]  # 1: each channel its own noise; 0: mixtures of all
    matrices = np.zeros((n, 4, 5))
    matrices[:, :3, :3] = amplitude * (own * np.eye(3) + (1 - own) * rng.standard_normal((n, 3, 3)) / np.sqrt(3))
    matrices[:, :3, 4] = rng.uniform(0.1, 0.9, (n, 3))
    matrices[:, 3, 3] = 1.0
    return matrices


def _rotation(angles: np.ndarray) -> np.ndarray:
    """``[n, 2, 2]`` rotations by ``angles`` ``[n]``."""
    rotations = np.empty((len(angles), 2, 2))
    rotations[:, 0, 0] = rotations[:, 1, 1] = np.cos(angles)
    rotations[:, 1, 0] = np.sin(angles)
    rotations[:, 0, 1] = -rotations[:, 1, 0]
    return rotations


def _about(centres: np.ndarray, linear: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """``[n, 3, 3]`` affines x -> centre + linear (x - centre) + shift (``[n, 2]``, ``[n, 2, 2]``, ``[n, 2]``)."""
    affine = np.zeros((len(centres), 3, 3))
    affine[:, :2, :2] = linear
    affine[:, :2, 2] = centres + shifts - np.einsum("nij,nj->ni", linear, centres)
    affine[:, 2, 2] = 1.0
    return affine


def _polar(rng: np.random.Generator, lengths: np.ndarray) -> np.ndarray:
    """``[n, 2]`` vectors of ``lengths`` in uniformly random directions."""
    angles = rng.uniform(0, 2 * np.pi, len(lengths))
    vectors = np.empty((len(lengths), 2))
    vectors[:, 0] = lengths * np.cos(angles)
    vectors[:, 1] = lengths * np.sin(angles)
    return vectors


def _log_uniform(rng: np.random.Generator, low: float, high: float, n: int) -> np.ndarray:
    return np.exp(rng.uniform(np.log(low), np.log(high), n))
