"""Compiled ray casting of the synthetic source: box projection, ground, backdrop, slab tests.

The per-pixel work of :class:`~envs.sources.synthetic.render.Renderer` as numba kernels: one
thread, IEEE arithmetic in a fixed order (no ``fastmath``: no reassociation, no contraction into
fused multiply-adds), so a frame is the same on every run. The cast leaves the nearest hit of every
pixel in two arrays: its ray parameter ``t`` (camera z, float32) and its surface (int32 row of the
surface table: 0 ground, 1 backdrop, ``2 + 3 box + slab`` for the faces of box ``box`` across e1,
e2 and y). A candidate replaces the current hit when its ``t`` is smaller, or equal with a smaller
surface, so the result does not depend on the order boxes are cast in.

Per-pixel arrays are tile-major, ``[..., tiles, 64]``: tile ``ty * tiles_x + tx`` of the image
padded to whole 8 x 8 tiles, lane ``8 ly + lx`` within it (pixel row 8 ty + ly, column 8 tx + lx).
Tiles are the unit of culling, and 64 contiguous lanes are what the compiler turns into vector
instructions, 8 floats at a time (over image-shaped arrays, the loops over the 8 pixels of a tile
row stayed scalar and the box pass took 3-4 times as long).

numba's on-disk cache (``cache=True``) is invalidated by edits to this file only, so the kernels
take everything else they depend on (box columns, table layout) as arguments.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["LANES", "NEAR", "TILE", "cast_environment", "merge_boxes", "project_boxes"]

#: Side of a culling tile (pixels), and its number of pixels.
TILE = 8
LANES = TILE * TILE
#: Near plane (m): nothing closer to the camera is drawn.
NEAR = 0.05
_NEAR = np.float32(NEAR)
_ONE = np.float32(1.0)
_TINY = np.float32(1e-9)
_GROUND, _BACKDROP = np.int32(0), np.int32(1)
_SLAB_E1, _SLAB_E2, _SLAB_Y = np.int32(0), np.int32(1), np.int32(2)


@njit(cache=True, error_model="numpy")
def project_boxes(
    boxes: np.ndarray, rot: np.ndarray, centre: np.ndarray, K: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """Which boxes project into the image, how near they come, and the tiles they may cover.

    The part of a box in front of the near plane is the hull of its corners there and of its
    edges' crossings of the plane; the bounding box of its projection, with a pixel of margin for
    rounding, gives the tile range.

    Args:
        boxes: ``[n, 8]`` float64 box geometry, columns cx, cz, ex, ez, h1, h2, ytop, ybot (world,
            y down; centre, unit across-axis e1 = (ex, ez), half sizes along e1 and e2 = (-ez, ex)).
        rot: ``[3, 3]`` float64 camera-to-world rotation R.
        centre: ``[3]`` float64 camera centre c (world).
        K: ``[3, 3]`` float64 intrinsics.
        height, width: image size (pixels).

    Returns:
        ``(keep, zmin, tiles)``: ``[n]`` bool, whether the box's projection meets the image;
        ``[n]`` float64 camera z of its nearest point in front of the near plane (inf if none);
        ``[n, 4]`` int64 tile ranges tx0, tx1, ty0, ty1 (inclusive, clipped to the image).
    """
    n = boxes.shape[0]
    tiles_x, tiles_y = -(-width // TILE), -(-height // TILE)
    keep = np.zeros(n, np.bool_)
    zmin = np.full(n, np.inf)
    tiles = np.zeros((n, 4), np.int64)
    points = np.empty((20, 3))  # camera coordinates of the 8 corners, then of up to 12 edge crossings
    for i in range(n):
        cx, cz, ex, ez = boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3]
        h1, h2, ytop, ybot = boxes[i, 4], boxes[i, 5], boxes[i, 6], boxes[i, 7]
        for k in range(8):  # corner k: bit 0 picks -/+ along e1, bit 1 along e2, bit 2 top/bottom
            s1 = h1 if k & 1 else -h1
            s2 = h2 if k & 2 else -h2
            wx = cx + s1 * ex + s2 * -ez - centre[0]
            wy = (ybot if k & 4 else ytop) - centre[1]
            wz = cz + s1 * ez + s2 * ex - centre[2]
            for j in range(3):  # R^T (X - c)
                points[k, j] = wx * rot[0, j] + wy * rot[1, j] + wz * rot[2, j]
        m = 8
        for k in range(8):
            for b in range(3):
                k1 = k | (1 << b)
                if k1 == k:
                    continue
                z0, z1 = points[k, 2], points[k1, 2]
                if (z0 - NEAR) * (z1 - NEAR) < 0.0:
                    f = (NEAR - z0) / (z1 - z0)
                    for j in range(3):
                        points[m, j] = points[k, j] + f * (points[k1, j] - points[k, j])
                    m += 1
        umin = vmin = np.inf
        umax = vmax = -np.inf
        for q in range(m):
            z = points[q, 2]
            if z >= NEAR - 1e-9:
                u = K[0, 0] * points[q, 0] / z + K[0, 2]
                v = K[1, 1] * points[q, 1] / z + K[1, 2]
                umin, umax = min(umin, u), max(umax, u)
                vmin, vmax = min(vmin, v), max(vmax, v)
                zmin[i] = min(zmin[i], z)
        keep[i] = zmin[i] < np.inf and umax >= -1.0 and umin <= width and vmax >= -1.0 and vmin <= height
        if keep[i]:
            tiles[i, 0] = min(max(np.floor(umin - 1.0) // TILE, 0), tiles_x - 1)
            tiles[i, 1] = min(max(np.floor(umax + 1.0) // TILE, 0), tiles_x - 1)
            tiles[i, 2] = min(max(np.floor(vmin - 1.0) // TILE, 0), tiles_y - 1)
            tiles[i, 3] = min(max(np.floor(vmax + 1.0) // TILE, 0), tiles_y - 1)
    return keep, zmin, tiles


@njit(cache=True, error_model="numpy")
def cast_environment(
    rays: np.ndarray,
    rot: np.ndarray,
    ground: np.float32,
    ox: np.float32,
    oz: np.float32,
    c: np.float32,
    d: np.ndarray,
    t: np.ndarray,
    surface: np.ndarray,
) -> None:  # pragma: no cover
    """World ray directions, and the ground or backdrop hit of every pixel.

    Args:
        rays: ``[3, tiles, 64]`` float32 camera rays K^-1 [u, v, 1] (z = 1).
        rot: ``[3, 3]`` float32 camera-to-world rotation R.
        ground: float32 y of the ground plane minus the camera's y (world, y down).
        ox, oz: float32 camera x, z relative to the backdrop cylinder's axis.
        c: float32 ox^2 + oz^2 - radius^2 of the backdrop (negative: the camera is inside).
        d: ``[3, tiles, 64]`` float32 output, world directions R K^-1 [u, v, 1] (camera z = 1).
        t: ``[tiles, 64]`` float32 output, camera z of the hit.
        surface: ``[tiles, 64]`` int32 output, 0 (ground) or 1 (backdrop).
    """
    for tile in range(t.shape[0]):
        for i in range(LANES):
            rx, ry, rz = rays[0, tile, i], rays[1, tile, i], rays[2, tile, i]
            dx = rx * rot[0, 0] + ry * rot[0, 1] + rz * rot[0, 2]
            dy = rx * rot[1, 0] + ry * rot[1, 1] + rz * rot[1, 2]
            dz = rx * rot[2, 0] + ry * rot[2, 1] + rz * rot[2, 2]
            d[0, tile, i], d[1, tile, i], d[2, tile, i] = dx, dy, dz
            # Rays at or above the horizon meet the ground "at" ~1e9 m, behind the backdrop.
            t_ground = ground / (dy if dy > _TINY else _TINY)
            # The far root of |o + t d_xz| = radius: t = (sqrt(b^2 - a c) - b) / a.
            a = dx * dx + dz * dz
            b = dx * ox + dz * oz
            t_back = (np.sqrt(b * b - a * c) - b) / a
            back = t_back < t_ground
            t[tile, i] = t_back if back else t_ground
            surface[tile, i] = _BACKDROP if back else _GROUND


@njit(cache=True, error_model="numpy")
def _slab_tile(
    d: np.ndarray,
    t: np.ndarray,
    surface: np.ndarray,
    tile: int,
    ex: np.float32,
    ez: np.float32,
    lo: tuple,
    hi: tuple,
    first: np.int32,
) -> None:  # pragma: no cover
    """Slab test of one box against the 64 pixels of ``tile``; keeps the nearer hits in place.

    ``lo``, ``hi``: the box's three float32 slab bounds; ``first``: the table row of its first face.
    """
    for i in range(LANES):
        dx, dy, dz = d[0, tile, i], d[1, tile, i], d[2, tile, i]
        # The slab bounds are never exactly 0, so 0 * inf (a NaN) cannot occur.
        inv = _ONE / (ex * dx + ez * dz)  # across e1 = (ex, ez)
        ta, tb = lo[0] * inv, hi[0] * inv
        t_in, t_out = min(ta, tb), max(ta, tb)
        slab = _SLAB_E1
        inv = _ONE / (ex * dz - ez * dx)  # across e2 = (-ez, ex)
        ta, tb = lo[1] * inv, hi[1] * inv
        enter = min(ta, tb)
        slab = _SLAB_E2 if enter > t_in else slab
        t_in = enter if enter > t_in else t_in
        t_out = min(t_out, max(ta, tb))
        inv = _ONE / dy  # between the top and the bottom
        ta, tb = lo[2] * inv, hi[2] * inv
        enter = min(ta, tb)
        slab = _SLAB_Y if enter > t_in else slab
        t_in = enter if enter > t_in else t_in
        t_out = min(t_out, max(ta, tb))
        # The camera is never inside a box, so a hit in front has near < t_in < t_out. Selects and
        # unconditional stores, not branches: the 64 lanes go through as vectors.
        t_in = _NEAR if t_in < _NEAR else t_in
        s = first + slab
        current, current_s = t[tile, i], surface[tile, i]
        nearer = (t_in < current) | ((t_in == current) & (s < current_s))
        hit = (t_in < t_out) & nearer
        t[tile, i] = t_in if hit else current
        surface[tile, i] = s if hit else current_s


@njit(cache=True, error_model="numpy")
def merge_boxes(
    d: np.ndarray,
    t: np.ndarray,
    surface: np.ndarray,
    e1: np.ndarray,
    slab_lo: np.ndarray,
    slab_hi: np.ndarray,
    zmin: np.ndarray,
    tiles: np.ndarray,
    passes: np.ndarray,
    tiles_x: int,
) -> int:  # pragma: no cover
    """Slab-test every box against the tiles its projection touches; keep the nearest hits.

    Boxes are cast in passes by the camera z of their nearest point, near ones first; a (box,
    tile) pair is skipped when every pixel of the tile is already nearer than the box can be (as
    of the start of the pass), which is what makes near facades hide the city behind them.

    Args:
        d: ``[3, tiles, 64]`` float32 world ray directions (camera z = 1).
        t, surface: ``[tiles, 64]`` float32 / int32 nearest hits so far (updated in place).
        e1: ``[n, 2]`` float32 box across-axes (ex, ez); e2 = (-ez, ex).
        slab_lo, slab_hi: ``[3, n]`` float32 slab bounds of the ray parameter numerators along e1,
            e2 and y, camera at the origin (nonzero).
        zmin: ``[n]`` float64 camera z of each box's nearest point in front of the near plane.
        tiles: ``[n, 4]`` int64 tile ranges tx0, tx1, ty0, ty1 (inclusive) of each projection.
        passes: ``[m + 1]`` float64 pass edges of zmin, increasing.
        tiles_x: tiles per row of the image.

    Returns:
        The number of (box, tile) pairs tested.
    """
    pairs = 0
    farthest = np.empty(t.shape[0], np.float32)
    for p in range(passes.size - 1):
        lo_z, hi_z = passes[p], passes[p + 1]
        if not np.any((zmin >= lo_z) & (zmin < hi_z)):
            continue
        for tile in range(t.shape[0]):
            farthest[tile] = t[tile].max()
        for box in range(zmin.size):
            z = zmin[box]
            if not (z >= lo_z and z < hi_z):
                continue
            lo = (slab_lo[0, box], slab_lo[1, box], slab_lo[2, box])
            hi = (slab_hi[0, box], slab_hi[1, box], slab_hi[2, box])
            first = np.int32(2 + 3 * box)
            for ty in range(tiles[box, 2], tiles[box, 3] + 1):
                for tile in range(ty * tiles_x + tiles[box, 0], ty * tiles_x + tiles[box, 1] + 1):
                    if z <= farthest[tile]:
                        pairs += 1
                        _slab_tile(d, t, surface, tile, e1[box, 0], e1[box, 1], lo, hi, first)
    return pairs
