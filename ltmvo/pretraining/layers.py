"""Affine layers composited in depth order: both frames of a pair, the flow and its validity.

A :class:`Layer` is a source image (RGB and an opacity) with an affine map from frame-1 pixels to
source coordinates and an affine motion from frame-1 to frame-2 pixels. Each frame inverse-maps
every pixel into every layer's source (``cv2.warpAffine``, bilinear; the coordinates are exact
affine images, which OpenCV resolves to 1/32 texel), so a layer's flow is exactly its motion's
displacement, and a frame-1 pixel and the frame-2 point it moves to sample the same source point.

Affines are ``[3, 3]`` float64 matrices on homogeneous pixel coordinates (u, v, 1), u the column,
pixel centres at integers.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

__all__ = ["Layer", "Box", "draw_frame", "flow_and_validity"]

MIXED = 0.01
"""Opacity below which a layer counts as absent at a pixel, above ``1 - MIXED`` as opaque."""

Box = tuple[int, int, int, int]
"""``(u0, v0, u1, v1)``: a pixel box, ends exclusive."""


class Layer(NamedTuple):
    """One layer of a pair.

    Attributes:
        source: ``[h, w, 4]`` float32: RGB (unclipped) and the opacity.
        wrap: the source repeats (the background's periodic tile), else it is transparent outside.
        to_source: ``([3, 3], [3, 3])``: frame-1 and frame-2 pixels -> source coordinates.
        motion: ``[3, 3]`` frame-1 pixel -> frame-2 pixel.
        boxes: the pixel boxes outside which the layer is transparent in frames 1 and 2 (``None``:
            wholly outside that frame).
    """

    source: np.ndarray
    wrap: bool
    to_source: tuple[np.ndarray, np.ndarray]
    motion: np.ndarray
    boxes: tuple[Box | None, Box | None]


def draw_frame(layers: list[Layer], frame: int, out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Composite frame ``frame`` (0 or 1) of ``layers`` (background first) back to front.

    Args:
        layers: the background (opaque everywhere) and the shapes in depth order.
        frame: 0 or 1.
        out: ``[H, W, 3]`` float32, overwritten with the frame's RGB (unclipped).

    Returns:
        ``owner``, ``[H, W]`` int64: the top layer with opacity >= 0.5 at each pixel, and ``clean``,
        ``[H, W]`` bool: that layer is opaque there and every layer above it absent.
    """
    h, w = out.shape[:2]
    composite = _draw(layers[0], frame, (0, 0, w, h))
    owner, clean = np.zeros((h, w), np.int64), np.ones((h, w), bool)
    for index, layer in enumerate(layers[1:], start=1):
        box = layer.boxes[frame]
        if box is None:
            continue
        u0, v0, u1, v1 = box
        drawn = _draw(layer, frame, box)
        opacity = drawn[..., 3]
        region = composite[v0:v1, u0:u1]
        region += opacity[..., None] * (drawn - region)
        above = opacity >= 0.5
        np.copyto(owner[v0:v1, u0:u1], index, where=above)
        mine = clean[v0:v1, u0:u1]
        mine &= opacity <= MIXED
        mine |= opacity >= 1.0 - MIXED
    out[...] = composite[..., :3]
    return owner, clean


def _draw(layer: Layer, frame: int, box: Box) -> np.ndarray:
    """``[v1 - v0, u1 - u0, 4]`` RGB and opacity of ``layer`` over ``box`` of frame ``frame``."""
    u0, v0, u1, v1 = box
    to_source = layer.to_source[frame] @ np.array([[1.0, 0.0, u0], [0.0, 1.0, v0], [0.0, 0.0, 1.0]])
    border = cv2.BORDER_WRAP if layer.wrap else cv2.BORDER_CONSTANT
    return cv2.warpAffine(
        layer.source,
        to_source[:2],
        (u1 - u0, v1 - v0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=border,
    )


def flow_and_validity(
    layers: list[Layer],
    owners: tuple[np.ndarray, np.ndarray],
    cleans: tuple[np.ndarray, np.ndarray],
    grid: tuple[np.ndarray, np.ndarray],
    flow: np.ndarray,
) -> np.ndarray:
    """Write each pixel's flow (its frame-1 owner's motion) into ``flow``; return its validity.

    Args:
        layers: as drawn.
        owners: :func:`draw_frame`'s owners of frames 1 and 2.
        cleans: :func:`draw_frame`'s clean maps of frames 1 and 2.
        grid: ``([H, W], [H, W])`` float64 pixel coordinates u, v.
        flow: ``[H, W, 2]`` float32, overwritten with (u, v) displacements.

    Returns:
        ``[H, W]`` bool: the pixel is clean in frame 1, lands inside frame 2, and the four frame-2
        pixels that bilinear sampling at p + F(p) reads are clean and show the same layer.
    """
    owner1 = owners[0]
    u, v = grid
    h, w = owner1.shape
    moved_u, moved_v = _moved(layers[0].motion, u, v)
    for index, layer in enumerate(layers[1:], start=1):
        box = layer.boxes[0]
        if box is None:
            continue
        u0, v0, u1, v1 = box
        mine = owner1[v0:v1, u0:u1] == index
        mu, mv = _moved(layer.motion, u[v0:v1, u0:u1], v[v0:v1, u0:u1])
        np.copyto(moved_u[v0:v1, u0:u1], mu, where=mine)
        np.copyto(moved_v[v0:v1, u0:u1], mv, where=mine)
    flow[..., 0] = moved_u - u
    flow[..., 1] = moved_v - v
    inside = (moved_u >= 0) & (moved_u <= w - 1) & (moved_v >= 0) & (moved_v <= h - 1)
    seen = np.where(cleans[1], owners[1], -1).ravel()
    corner = np.clip(moved_v.astype(np.int64), 0, h - 2) * w + np.clip(moved_u.astype(np.int64), 0, w - 2)
    valid = cleans[0] & inside
    for offset in (0, 1, w, w + 1):
        valid &= np.take(seen, corner + offset) == owner1
    return valid


def _moved(motion: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (motion[0, 0] * u + motion[0, 1] * v + motion[0, 2], motion[1, 0] * u + motion[1, 1] * v + motion[1, 2])
