"""Compiled ray casting of the synthetic source: ground, backdrop and box slab tests per pixel.

The per-pixel work of :class:`~envs.sources.synthetic_render.Renderer` as numba kernels, one
thread, IEEE float32 arithmetic in a fixed order (no ``fastmath``: no reassociation, no fused
multiply-adds), so a frame is the same on every run and every machine. Each kernel writes the
nearest hit of every pixel into two arrays: its ray parameter ``t`` (camera z, float32) and its
surface (int32 row of the surface table: 0 ground, 1 backdrop, 2 + 3 box + slab for the faces of
box ``box`` across e1, e2 and y). A candidate replaces the current hit when its ``t`` is smaller,
or equal with a smaller surface, so the result does not depend on the order boxes are cast in.

Arrays cover the image padded to whole 8 x 8 tiles: tiles are the unit of culling.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["TILE", "cast_environment", "merge_boxes"]

#: Side of a culling tile (pixels).
TILE = 8
_NEAR = np.float32(0.05)
_INF = np.float32(np.inf)
_ONE = np.float32(1.0)
_TINY = np.float32(1e-9)


@njit(cache=True, error_model="numpy")
def cast_environment(rays: np.ndarray, rot: np.ndarray, ground: np.float32, ox: np.float32, oz: np.float32,
                     c: np.float32, d: np.ndarray, t: np.ndarray, surface: np.ndarray) -> None:  # pragma: no cover
    """World ray directions, and the ground or backdrop hit of every pixel.

    Args:
        rays: ``[3, H, W]`` float32 camera rays K^-1 [u, v, 1] (z = 1).
        rot: ``[3, 3]`` float32 camera-to-world rotation R.
        ground: float32 y of the ground plane minus the camera's y (world, y down).
        ox, oz: float32 camera x, z relative to the backdrop cylinder's axis.
        c: float32 ox^2 + oz^2 - radius^2 of the backdrop (negative: the camera is inside).
        d: ``[3, H, W]`` float32 output, world directions R K^-1 [u, v, 1] (camera z = 1).
        t: ``[H, W]`` float32 output, camera z of the hit.
        surface: ``[H, W]`` int32 output, 0 (ground) or 1 (backdrop).
    """
    height, width = t.shape
    for r in range(height):
        for col in range(width):
            rx, ry, rz = rays[0, r, col], rays[1, r, col], rays[2, r, col]
            dx = rx * rot[0, 0] + ry * rot[0, 1] + rz * rot[0, 2]
            dy = rx * rot[1, 0] + ry * rot[1, 1] + rz * rot[1, 2]
            dz = rx * rot[2, 0] + ry * rot[2, 1] + rz * rot[2, 2]
            d[0, r, col], d[1, r, col], d[2, r, col] = dx, dy, dz
            # Rays at or above the horizon meet the ground "at" ~1e9 m, behind the backdrop.
            t_ground = ground / (dy if dy > _TINY else _TINY)
            # The far root of |o + t d_xz| = radius: t = (sqrt(b^2 - a c) - b) / a.
            a = dx * dx + dz * dz
            b = dx * ox + dz * oz
            t_back = (np.sqrt(b * b - a * c) - b) / a
            if t_back < t_ground:
                t[r, col], surface[r, col] = t_back, 1
            else:
                t[r, col], surface[r, col] = t_ground, 0


@njit(cache=True)
def _tile_farthest(t: np.ndarray, farthest: np.ndarray) -> None:  # pragma: no cover
    """Largest ``t`` of each tile, ``farthest`` ``[H / TILE, W / TILE]``."""
    for ty in range(farthest.shape[0]):
        for tx in range(farthest.shape[1]):
            m = t[ty * TILE, tx * TILE]
            for r in range(ty * TILE, ty * TILE + TILE):
                for col in range(tx * TILE, tx * TILE + TILE):
                    if t[r, col] > m:
                        m = t[r, col]
            farthest[ty, tx] = m


@njit(cache=True, error_model="numpy")
def _slab_tile(d: np.ndarray, t: np.ndarray, surface: np.ndarray, ty: int, tx: int, ex: np.float32,
               ez: np.float32, lo: np.ndarray, hi: np.ndarray, first: int) -> None:  # pragma: no cover
    """Slab test of one box against the pixels of tile (ty, tx); keeps the nearer hits in place."""
    for r in range(ty * TILE, ty * TILE + TILE):
        for col in range(tx * TILE, tx * TILE + TILE):
            dx, dy, dz = d[0, r, col], d[1, r, col], d[2, r, col]
            # The slab bounds are never exactly 0, so 0 * inf (a NaN) cannot occur.
            inv = _ONE / (ex * dx + ez * dz)  # across e1 = (ex, ez)
            ta, tb = lo[0] * inv, hi[0] * inv
            t_in, t_out = min(ta, tb), max(ta, tb)
            slab = 0
            inv = _ONE / (ex * dz - ez * dx)  # across e2 = (-ez, ex)
            ta, tb = lo[1] * inv, hi[1] * inv
            enter = min(ta, tb)
            if enter > t_in:
                t_in, slab = enter, 1
            t_out = min(t_out, max(ta, tb))
            inv = _ONE / dy  # between the top and the bottom
            ta, tb = lo[2] * inv, hi[2] * inv
            enter = min(ta, tb)
            if enter > t_in:
                t_in, slab = enter, 2
            t_out = min(t_out, max(ta, tb))
            # The camera is never inside a box, so a hit in front has near < t_in < t_out.
            if t_in < _NEAR:
                t_in = _NEAR
            if t_out <= t_in:
                continue
            s = first + slab
            if t_in < t[r, col] or (t_in == t[r, col] and s < surface[r, col]):
                t[r, col], surface[r, col] = t_in, s


@njit(cache=True, error_model="numpy")
def merge_boxes(d: np.ndarray, t: np.ndarray, surface: np.ndarray, e1: np.ndarray, slab_lo: np.ndarray,
                slab_hi: np.ndarray, zmin: np.ndarray, tiles: np.ndarray, passes: np.ndarray,
                farthest: np.ndarray) -> int:  # pragma: no cover
    """Slab-test every box against the tiles its projection touches; keep the nearest hits.

    Boxes are cast in passes by the camera z of their nearest point, near ones first; a (box,
    tile) pair is skipped when every pixel of the tile is already nearer than the box can be
    (as of the start of the pass), which is what makes near facades hide the city behind them.

    Args:
        d: ``[3, H, W]`` float32 world ray directions (camera z = 1).
        t, surface: ``[H, W]`` float32 / int32 nearest hits so far (updated in place).
        e1: ``[n, 2]`` float32 box across-axes (ex, ez); e2 = (-ez, ex).
        slab_lo, slab_hi: ``[3, n]`` float32 slab bounds of the ray parameter numerators along e1,
            e2 and y, camera at the origin (nonzero).
        zmin: ``[n]`` float64 camera z of each box's nearest point in front of the near plane.
        tiles: ``[n, 4]`` int64 tile ranges tx0, tx1, ty0, ty1 (inclusive) of each projection.
        passes: ``[m + 1]`` float64 pass edges of zmin, increasing.
        farthest: ``[H / TILE, W / TILE]`` float32 scratch.

    Returns:
        The number of (box, tile) pairs tested (for profiling).
    """
    pairs = 0
    for p in range(passes.size - 1):
        lo_z, hi_z = passes[p], passes[p + 1]
        _tile_farthest(t, farthest)
        for box in range(zmin.size):
            z = zmin[box]
            if not (z >= lo_z and z < hi_z):
                continue
            for ty in range(tiles[box, 2], tiles[box, 3] + 1):
                for tx in range(tiles[box, 0], tiles[box, 1] + 1):
                    if z <= farthest[ty, tx]:
                        pairs += 1
                        _slab_tile(d, t, surface, ty, tx, e1[box, 0], e1[box, 1], slab_lo[:, box],
                                   slab_hi[:, box], 2 + 3 * box)
    return pairs
