"""Ray casting of a :class:`~envs.sources.synthetic.scene.StreetScene`.

One ray per pixel centre, r(t) = c + t R K^-1 [u, v, 1]^T: the ray parameter t is the camera z of
the point it reaches, so the depth map is the nearest hit's t, exactly. The nearest hit is the
minimum over

- the ground plane and the backdrop cylinder, solved in closed form for every pixel;
- the boxes, by the slab test, run only on the 8x8 pixel tiles that a box's projected bounding
  box touches and that are not already entirely closer than the box's nearest point (boxes are
  cast in three passes by distance, so that near facades hide what is behind them).

Per frame, the boxes near the camera are projected and reduced to those that meet the image, with
their tile ranges and slab bounds, in one compiled loop over a few hundred boxes; the per-pixel
work (a few hundred operations on each of ~50k pixels) is three compiled passes over tile-major
arrays: ground and backdrop, boxes, shading (:mod:`envs.sources.synthetic.kernels_cast`,
:mod:`envs.sources.synthetic.kernels_shade`). Written as NumPy array operations, the same work
spent most of its time allocating and re-reading temporaries and ran about 2.5 times slower.
The kernels are compiled on first use and cached on disk beside their modules (numba's
``cache=True``): the first process after an edit spends several seconds compiling, later ones
load the compiled code in a fraction of a second.
"""

from __future__ import annotations

import numpy as np

from envs.sources.synthetic.kernels_cast import LANES, TILE, cast_environment, merge_boxes, project_boxes
from envs.sources.synthetic.scene import BOX_COLUMNS, StreetScene
from envs.sources.synthetic.shade import Shader

__all__ = ["Renderer"]

#: Boxes are looked up from this far behind to this far ahead of the camera (m of arc length).
VIEW_BEHIND, VIEW_AHEAD = 90.0, 400.0
#: Boxes are cast in passes by the camera z of their nearest point (m): [0, 25), [25, 70), [70, inf).
_PASSES = np.array([0.0, 25.0, 70.0, np.inf])
_C = {name: i for i, name in enumerate(BOX_COLUMNS)}
_GEOMETRY = [_C[name] for name in ("cx", "cz", "ex", "ez", "h1", "h2", "ytop", "ybot")]  # project_boxes' columns


def _nonzero(values: np.ndarray) -> np.ndarray:
    """float32 copy with exact zeros nudged to 1e-6 (a slab plane through the camera)."""
    out = values.astype(np.float32)
    out[out == 0.0] = np.float32(1e-6)
    return out


class Renderer:
    """Renders images and depth maps of a scene for camera-to-world poses.

    A renderer keeps its per-pixel buffers between frames: use one per thread.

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
        self.tiles_y = -(-self.height // TILE)
        self.tiles_x = -(-self.width // TILE)
        # Rays of the grid padded to whole tiles, tile-major (see kernels_cast); the
        # padding is cast (tiles are culled whole) but never shaded.
        ty, tx, ly, lx = np.meshgrid(
            np.arange(self.tiles_y), np.arange(self.tiles_x), np.arange(TILE), np.arange(TILE), indexing="ij"
        )
        u = (tx * TILE + lx).reshape(-1).astype(np.float64)
        v = (ty * TILE + ly).reshape(-1).astype(np.float64)
        shape = (self.tiles_y * self.tiles_x, LANES)
        self.rays = (np.linalg.inv(self.K) @ np.stack([u, v, np.ones_like(u)])).astype(np.float32).reshape(3, *shape)
        self.shader = Shader(self.K, self.rays, texture_seed)
        self._d = np.empty_like(self.rays)
        self._t = np.empty(shape, np.float32)
        self._surface = np.empty(shape, np.int32)

    def render(self, pose: np.ndarray, arc: float) -> tuple[np.ndarray, np.ndarray]:
        """Image and depth seen from camera-to-world ``pose`` ``[4, 4]`` at road arc length ``arc``.

        Returns:
            ``(image, depth)``: uint8 ``[H, W, 3]`` RGB and float32 ``[H, W]`` camera-z depth (m).
        """
        rot = np.asarray(pose[:3, :3], dtype=np.float64)
        centre = np.asarray(pose[:3, 3], dtype=np.float64)
        scene = self.scene
        vis = self._visible_boxes(scene.boxes(arc - VIEW_BEHIND, arc + VIEW_AHEAD), rot, centre)
        f32 = np.float32
        ox = f32(centre[0] - scene.backdrop_centre[0])
        oz = f32(centre[2] - scene.backdrop_centre[1])
        cast_environment(
            self.rays,
            rot.astype(f32),
            f32(scene.ground_y - centre[1]),
            ox,
            oz,
            f32(ox * ox + oz * oz - f32(scene.backdrop_radius**2)),
            self._d,
            self._t,
            self._surface,
        )
        merge_boxes(
            self._d,
            self._t,
            self._surface,
            np.ascontiguousarray(vis["e1"], f32),
            vis["slab_lo"],
            vis["slab_hi"],
            vis["zmin"],
            vis["tiles"],
            _PASSES,
            self.tiles_x,
        )
        image = np.empty((self.height, self.width, 3), np.uint8)
        depth = np.empty((self.height, self.width), np.float32)
        self.shader.shade(
            self._d,
            self._t,
            self._surface,
            Shader.surface_table(vis, centre),
            centre,
            scene.backdrop_centre,
            scene.backdrop_radius,
            self.tiles_x,
            TILE,
            image,
            depth,
        )
        return image, depth

    def _visible_boxes(self, boxes: np.ndarray, rot: np.ndarray, centre: np.ndarray) -> dict[str, np.ndarray]:
        """Boxes whose projection meets the image: tile ranges, nearest camera z, slab parameters."""
        keep, zmin, tiles = project_boxes(boxes[:, _GEOMETRY], rot, centre, self.K, self.height, self.width)
        boxes = boxes[keep]
        e1 = boxes[:, [_C["ex"], _C["ez"]]]
        e2 = np.stack([-e1[:, 1], e1[:, 0]], -1)
        rel = centre[[0, 2]] - boxes[:, 0:2]
        o1, o2 = np.sum(rel * e1, 1), np.sum(rel * e2, 1)
        h1, h2 = boxes[:, _C["h1"]], boxes[:, _C["h2"]]
        return {
            "boxes": boxes,
            "e1": e1,
            "e2": e2,
            "o1": o1,
            "o2": o2,
            "zmin": zmin[keep],
            "tiles": tiles[keep],
            # Slab bounds of the ray parameter numerators, camera at the origin: e1, e2, then y.
            "slab_lo": _nonzero(np.stack([-h1 - o1, -h2 - o2, boxes[:, _C["ytop"]] - centre[1]])),
            "slab_hi": _nonzero(np.stack([h1 - o1, h2 - o2, boxes[:, _C["ybot"]] - centre[1]])),
        }
