"""Vectorised ray casting of a :class:`~envs.sources.synthetic_scene.StreetScene`.

One ray per pixel centre, r(t) = c + t R K^-1 [u, v, 1]^T: the ray parameter t is the camera z of
the point it reaches, so the depth map is the nearest hit's t, exactly. The nearest hit is the
minimum over

- the ground plane and the backdrop cylinder, solved in closed form for every pixel;
- the boxes, by the slab test, run only on the 8x8 pixel tiles that a box's projected bounding
  box touches and that are not already entirely closer than the box's nearest point (boxes are
  cast in three passes by distance, so that near facades hide what is behind them). Pixels are
  stored tile by tile, so a (box, tile) pair is a row of 64 lanes and all pairs of a pass are
  tested at once. Sorted by tile, the pairs are merged per pixel with one segmented minimum of
  the key ``bits(t) << 20 | surface``: a positive float's bit pattern orders like the float, so
  the integer minimum picks the nearest surface and carries its identity along.

NumPy allocates a fresh array per operation unless told otherwise, and at these sizes that costs
more than the arithmetic, so the hot paths write into reused buffers (``out=``). (Splitting the
image over two threads was tried and measured no faster: the thousand short NumPy calls of a
frame spend their time handing the GIL back and forth.)
"""

from __future__ import annotations

import numpy as np

from envs.sources.synthetic_scene import BOX_COLUMNS, StreetScene
from envs.sources.synthetic_shade import Buffers, Shader, rotate

__all__ = ["Renderer"]

_TILE = 8
_LANES = _TILE * _TILE
_NEAR = 0.05
ROW_BITS = 20
ROW_MASK = (1 << ROW_BITS) - 1
#: Boxes are looked up from this far behind to this far ahead of the camera (m of arc length).
VIEW_BEHIND, VIEW_AHEAD = 90.0, 400.0
#: Boxes are cast in passes by the camera z of their nearest point (m): [0, 25), [25, 70), [70, inf).
_PASSES = (25.0, 70.0)
_C = {name: i for i, name in enumerate(BOX_COLUMNS)}
# Corner k of a box: bit 0 picks -/+ along e1, bit 1 along e2, bit 2 top/bottom.
_CORNER_BITS = np.array([[(k >> b) & 1 for b in range(3)] for k in range(8)])
_EDGES = np.array([(k, k | (1 << b)) for k in range(8) for b in range(3) if not k & (1 << b)])


def _nonzero(values: np.ndarray) -> np.ndarray:
    """float32 copy with exact zeros nudged to 1e-6 (a slab plane through the camera)."""
    out = values.astype(np.float32)
    out[out == 0.0] = np.float32(1e-6)
    return out


class Renderer:
    """Renders images and depth maps of a scene for camera-to-world poses.

    Args:
        scene: the street scene.
        K: ``[3, 3]`` intrinsics in pixels of the ``height`` x ``width`` image.
        height, width: image size.
        texture_seed: seed of the noise tiles and of the hue direction.
    """

    def __init__(self, scene: StreetScene, K: np.ndarray, height: int, width: int, texture_seed: int) -> None:
        self.scene = scene
        self.height, self.width = int(height), int(width)
        self.K = np.asarray(K, dtype=np.float64)
        self.tiles_y = -(-self.height // _TILE)
        self.tiles_x = -(-self.width // _TILE)
        # Pixel (r, c) of the image is element perm[r * W + c] of the tile-major arrays.
        rows, cols = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        tile = (rows // _TILE) * self.tiles_x + cols // _TILE
        self.perm = (tile * _LANES + (rows % _TILE) * _TILE + cols % _TILE).reshape(-1).astype(np.intp)
        self.strip = _Strip(self, 0, self.tiles_y, texture_seed)
        pixels = self.tiles_y * self.tiles_x * _LANES
        self._rgb = np.empty((pixels, 3), np.uint8)
        self._depth = np.empty(pixels, np.float32)

    def render(self, pose: np.ndarray, arc: float) -> tuple[np.ndarray, np.ndarray]:
        """Image and depth seen from camera-to-world ``pose`` ``[4, 4]`` at road arc length ``arc``.

        Returns:
            ``(image, depth)``: uint8 ``[H, W, 3]`` RGB and float32 ``[H, W]`` camera-z depth (m).
        """
        rot = np.asarray(pose[:3, :3], dtype=np.float64)
        centre = np.asarray(pose[:3, 3], dtype=np.float64)
        vis = self._visible_boxes(self.scene.boxes(arc - VIEW_BEHIND, arc + VIEW_AHEAD), rot, centre)
        table = np.ascontiguousarray(Shader.surface_table(vis, centre).T)
        self.strip.render(rot, centre, vis, table, self._rgb, self._depth)
        image = np.take(self._rgb, self.perm, axis=0).reshape(self.height, self.width, 3)
        return image, np.take(self._depth, self.perm).reshape(self.height, self.width)

    def _visible_boxes(self, boxes: np.ndarray, rot: np.ndarray, centre: np.ndarray) -> dict[str, np.ndarray]:
        """Boxes whose projection meets the image: pixel bounds, nearest camera z, slab parameters."""
        e1 = boxes[:, [_C["ex"], _C["ez"]]]
        e2 = np.stack([-e1[:, 1], e1[:, 0]], -1)
        signs = 2.0 * _CORNER_BITS[:, :2] - 1.0  # [8, 2]
        xz = (boxes[:, None, 0:2] + signs[None, :, 0:1] * boxes[:, None, _C["h1"], None] * e1[:, None]
              + signs[None, :, 1:2] * boxes[:, None, _C["h2"], None] * e2[:, None])
        y = np.where(_CORNER_BITS[None, :, 2] == 0, boxes[:, None, _C["ytop"]], boxes[:, None, _C["ybot"]])
        world = np.stack([xz[..., 0], y, xz[..., 1]], -1)  # [n, 8, 3]
        cam = (world - centre) @ rot  # rows: R^T (X - c)
        # The part of the box in front of the near plane: corners there, plus edge crossings.
        p0, p1 = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
        z0, z1 = p0[..., 2:3], p1[..., 2:3]
        crossing = (z0 - _NEAR) * (z1 - _NEAR) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            clipped = p0 + (_NEAR - z0) / (z1 - z0) * (p1 - p0)
            points = np.concatenate([cam, np.where(crossing, clipped, np.nan)], axis=1)  # [n, 20, 3]
            valid = points[..., 2] >= _NEAR - 1e-9
            u = self.K[0, 0] * points[..., 0] / points[..., 2] + self.K[0, 2]
            v = self.K[1, 1] * points[..., 1] / points[..., 2] + self.K[1, 2]
        inf = np.inf
        umin, umax = np.where(valid, u, inf).min(1), np.where(valid, u, -inf).max(1)
        vmin, vmax = np.where(valid, v, inf).min(1), np.where(valid, v, -inf).max(1)
        zmin = np.where(valid, points[..., 2], inf).min(1)
        keep = valid.any(1) & (umax >= -1.0) & (umin <= self.width) & (vmax >= -1.0) & (vmin <= self.height)
        boxes, e1, e2 = boxes[keep], e1[keep], e2[keep]
        rel = centre[[0, 2]] - boxes[:, 0:2]
        o1, o2 = np.sum(rel * e1, 1), np.sum(rel * e2, 1)
        h1, h2 = boxes[:, _C["h1"]], boxes[:, _C["h2"]]

        def tiles(values: np.ndarray, offset: float, count: int) -> np.ndarray:
            return np.clip(np.floor(values[keep] + offset) // _TILE, 0, count - 1).astype(np.int64)

        return {
            "boxes": boxes, "e1": e1, "e2": e2, "o1": o1, "o2": o2, "zmin": zmin[keep],
            # Tile ranges of the projection, with a pixel of margin for rounding.
            "tx0": tiles(umin, -1.0, self.tiles_x), "tx1": tiles(umax, 1.0, self.tiles_x),
            "ty0": tiles(vmin, -1.0, self.tiles_y), "ty1": tiles(vmax, 1.0, self.tiles_y),
            # Slab bounds of the ray parameter numerators, camera at the origin: e1, e2, then y.
            "slab_lo": _nonzero(np.stack([-h1 - o1, -h2 - o2, boxes[:, _C["ytop"]] - centre[1]])),
            "slab_hi": _nonzero(np.stack([h1 - o1, h2 - o2, boxes[:, _C["ybot"]] - centre[1]])),
        }


class _Strip:
    """Casting and shading of tile rows [row0, row1) of a :class:`Renderer`'s image (all of it, as used).

    Holds the rays and buffers of those pixels; a strip is independent of any other strip.
    """

    def __init__(self, renderer: Renderer, row0: int, row1: int, texture_seed: int) -> None:
        self.scene: StreetScene = renderer.scene
        self.tiles_x = renderer.tiles_x
        self.row0, self.row1 = row0, row1
        self.num_tiles = (row1 - row0) * self.tiles_x
        self.first = row0 * self.tiles_x * _LANES  # offset in the renderer's tile-major arrays
        ty, tx, ly, lx = np.meshgrid(np.arange(row0, row1), np.arange(self.tiles_x), np.arange(_TILE),
                                     np.arange(_TILE), indexing="ij")
        u = (tx * _TILE + lx).reshape(-1).astype(np.float64)
        v = (ty * _TILE + ly).reshape(-1).astype(np.float64)
        self.rays = (np.linalg.inv(renderer.K) @ np.stack([u, v, np.ones_like(u)])).astype(np.float32)
        self.shader = Shader(renderer.K, self.rays, texture_seed)
        self.buffers = Buffers()

    def render(self, rot: np.ndarray, centre: np.ndarray, vis: dict[str, np.ndarray], table: np.ndarray,
               rgb: np.ndarray, depth_out: np.ndarray) -> None:
        """Cast and shade this strip into its slice of ``rgb`` ``[P, 3]`` and ``depth_out`` ``[P]``."""
        buf = self.buffers
        n = self.rays.shape[1]
        d = rotate(rot, self.rays, buf.get("d", (3, n)), buf.get("rtmp", (n,)))
        key = self._environment_keys(d, centre)
        with np.errstate(divide="ignore"):
            inv_dy = np.divide(np.float32(1.0), d[1], out=buf.get("invdy", (n,)))
        # Near boxes first: what they cover is skipped for the boxes behind them.
        zmin = vis["zmin"]
        tiles_key = key.reshape(self.num_tiles, _LANES)
        for lo, hi in zip((0.0,) + _PASSES, _PASSES + (np.inf,)):
            selected = np.flatnonzero((zmin >= lo) & (zmin < hi))
            if selected.size:
                self._merge_boxes(tiles_key, vis, selected, d, inv_dy)
        row = np.bitwise_and(key, ROW_MASK, out=buf.get("row", (n,), np.intp), dtype=np.intp)
        bits = np.right_shift(key, ROW_BITS, out=buf.get("depth_bits", (n,), np.int64))
        depth = depth_out[self.first : self.first + n]
        np.copyto(depth.view(np.int32), bits, casting="unsafe")
        self.shader.shade(d, centre, depth, row, table, self.scene, rgb[self.first : self.first + n])

    def _environment_keys(self, d: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Keys of the ground (surface 0) or backdrop (surface 1) hit by every ray, ``[P]`` int64."""
        b = self.buffers
        n = d.shape[1]
        dx, dy, dz = d
        f32 = np.float32
        t_ground = np.maximum(dy, f32(1e-9), out=b.get("tg", (n,)))
        np.divide(f32(self.scene.ground_y - centre[1]), t_ground, out=t_ground)
        ox = f32(centre[0] - self.scene.backdrop_centre[0])
        oz = f32(centre[2] - self.scene.backdrop_centre[1])
        a = np.multiply(dx, dx, out=b.get("a", (n,)))
        tmp = np.multiply(dz, dz, out=b.get("tmp", (n,)))
        a += tmp
        bb = np.multiply(dx, ox, out=b.get("bb", (n,)))
        np.multiply(dz, oz, out=tmp)
        bb += tmp
        c = f32(ox * ox + oz * oz - self.scene.backdrop_radius**2)
        # t = (sqrt(b^2 - a c) - b) / a, the far root (the camera is inside the cylinder).
        t_back = np.multiply(bb, bb, out=b.get("tb", (n,)))
        np.multiply(a, c, out=tmp)
        t_back -= tmp
        np.sqrt(t_back, out=t_back)
        t_back -= bb
        t_back /= a
        backdrop = np.less(t_back, t_ground, out=b.get("isback", (n,), np.bool_))
        np.minimum(t_ground, t_back, out=t_ground)
        key = np.left_shift(t_ground.view(np.int32), ROW_BITS, out=b.get("key", (n,), np.int64), dtype=np.int64)
        key |= backdrop
        return key

    def _pairs(self, vis: dict[str, np.ndarray], selected: np.ndarray, tiles_key: np.ndarray) -> tuple[np.ndarray, ...]:
        """(box, tile) pairs of the ``selected`` boxes that may be visible, sorted by tile; group starts.

        Tiles are numbered within the strip.
        """
        ty0 = np.maximum(vis["ty0"][selected], self.row0)
        ty1 = np.minimum(vis["ty1"][selected], self.row1 - 1)
        tx0 = vis["tx0"][selected]
        nx = vis["tx1"][selected] - tx0 + 1
        count = nx * np.maximum(ty1 - ty0 + 1, 0)
        which = np.repeat(np.arange(selected.size), count)
        local = np.arange(which.size) - np.repeat(np.cumsum(count) - count, count)
        tile = (ty0[which] - self.row0 + local // nx[which]) * self.tiles_x + tx0[which] + local % nx[which]
        box = selected[which]
        # Drop pairs where every pixel of the tile is already nearer than the box can be.
        farthest = np.right_shift(tiles_key.max(axis=1), ROW_BITS).astype(np.int32).view(np.float32)
        shown = vis["zmin"][box] <= farthest[tile]
        box, tile = box[shown], tile[shown]
        # Pairs sorted by tile, so that one segmented minimum merges them per pixel.
        order = np.argsort(tile, kind="stable")
        box, tile = box[order], tile[order]
        starts = np.flatnonzero(np.concatenate([[True], tile[1:] != tile[:-1]])) if tile.size else tile
        return box, tile, starts

    def _merge_boxes(self, tiles_key: np.ndarray, vis: dict[str, np.ndarray], selected: np.ndarray,
                     d: np.ndarray, inv_dy: np.ndarray) -> None:
        """Slab-test the ``selected`` boxes against their tiles; keep the nearest hits (in place)."""
        box, tile, starts = self._pairs(vis, selected, tiles_key)
        n = box.size
        if n == 0:
            return
        b = self.buffers
        shape = (n, _LANES)
        f32 = np.float32
        dx = np.take(d[0].reshape(-1, _LANES), tile, axis=0, out=b.get("pdx", shape), mode="clip")
        dz = np.take(d[2].reshape(-1, _LANES), tile, axis=0, out=b.get("pdz", shape), mode="clip")
        ex, ez = b.get("pex", shape), b.get("pez", shape)
        np.copyto(ex, vis["e1"][box, 0:1].astype(f32))
        np.copyto(ez, vis["e1"][box, 1:2].astype(f32))
        inv, tmp = b.get("pinv", shape), b.get("ptmp", shape)
        ta, tb = b.get("pta", shape), b.get("ptb", shape)
        t_in, t_out = b.get("ptin", shape), b.get("ptout", shape)
        bound = b.get("pbound", shape)
        slab = b.get("pslab", shape, np.int32)
        larger = b.get("plarger", shape, np.bool_)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(3):
                if k == 0:  # 1 / (e1 . d)
                    np.multiply(ex, dx, out=inv)
                    np.multiply(ez, dz, out=tmp)
                    inv += tmp
                    np.divide(f32(1.0), inv, out=inv)
                elif k == 1:  # 1 / (e2 . d), e2 = (-ez, ex)
                    np.multiply(ex, dz, out=inv)
                    np.multiply(ez, dx, out=tmp)
                    inv -= tmp
                    np.divide(f32(1.0), inv, out=inv)
                else:
                    np.take(inv_dy.reshape(-1, _LANES), tile, axis=0, out=inv, mode="clip")
                # Bounds are never exactly 0, so 0 * inf (a NaN) cannot occur.
                np.copyto(bound, vis["slab_lo"][k, box][:, None])
                np.multiply(bound, inv, out=ta)
                np.copyto(bound, vis["slab_hi"][k, box][:, None])
                np.multiply(bound, inv, out=tb)
                if k == 0:
                    np.minimum(ta, tb, out=t_in)
                    np.maximum(ta, tb, out=t_out)
                    slab.fill(0)
                else:
                    np.minimum(ta, tb, out=tmp)
                    np.greater(tmp, t_in, out=larger)
                    np.copyto(slab, k, where=larger)
                    np.maximum(t_in, tmp, out=t_in)
                    np.maximum(ta, tb, out=tmp)
                    np.minimum(t_out, tmp, out=t_out)
            # The camera is never inside a box, so a hit in front has near < t_in < t_out; a miss
            # becomes t = inf, farther than the ground or backdrop behind every pixel.
            np.maximum(t_in, f32(_NEAR), out=t_in)
            np.copyto(t_in, f32(np.inf), where=np.less_equal(t_out, t_in, out=larger))
        slab += (2 + 3 * box).astype(np.int32)[:, None]
        pair_key = np.left_shift(t_in.view(np.int32), ROW_BITS, out=b.get("pkey", shape, np.int64), dtype=np.int64)
        np.bitwise_or(pair_key, slab, out=pair_key)
        nearest = np.minimum.reduceat(pair_key, starts, axis=0)
        rows = tile[starts]
        tiles_key[rows] = np.minimum(tiles_key[rows], nearest)
