"""Shading of the synthetic source: surface -> texture coordinates -> anti-aliased colour.

Each pixel's surface (ground, backdrop, or one face of a box) fixes its texture coordinates in
metres on that surface, (u, v), as affine functions of the ray. The two noise tiles are sampled
there bilinearly (as ``cv2.remap`` with ``INTER_LINEAR`` and ``BORDER_WRAP`` would) and each octave
is weighted by how many pixels its wavelength spans on the surface: 0 below 2 pixel footprints, 1
above 4, linear between. The footprint is t |d|^2 / (f |N.d|) (N the surface normal), so grazing
views and distant surfaces lose their fine octaves and nothing finer than the pixel grid can carry
reaches the image; what remains is a function of the surface point and of the footprint alone,
which changes little between frames. Shading is constant Lambertian (a fixed sun, baked into each
face's colour).

Per frame, :meth:`Shader.surface_table` gathers what each surface needs (NumPy, a few hundred
rows); the per-pixel work is one compiled kernel,
:func:`~envs.sources.synthetic.kernels_shade.shade_pixels`.
"""

from __future__ import annotations

import numpy as np

from envs.sources.synthetic.kernels_shade import TABLE_COLUMNS, shade_pixels
from envs.sources.synthetic.scene import (
    BACKDROP_COLOUR,
    BACKDROP_CONTRAST,
    BOX_COLUMNS,
    GROUND_COLOUR,
    GROUND_CONTRAST,
    OCTAVE_WAVELENGTHS,
    SUN,
    TILE_PERIODS,
    TILE_SIZE,
    chroma,
    noise_tiles,
)

__all__ = ["FADE_END", "FADE_START", "Shader"]

#: An octave is off below FADE_START pixels per wavelength and fully on above FADE_END.
FADE_START, FADE_END = 2.0, 4.0
_C = {name: i for i, name in enumerate(BOX_COLUMNS)}
# Columns of the per-surface table (see Shader.surface_table); the kernel defines the layout.
_EX, _EZ, _OFF_U, _OFF_V, _M0, _M2, _RGB, _SHADE_MID, _SHADE_HALF, _CONTRAST = (
    TABLE_COLUMNS.index(c)
    for c in ("ex", "ez", "off_u", "off_v", "m0", "m2", "r", "shade_mid", "shade_half", "contrast")
)
_COLUMNS = len(TABLE_COLUMNS)


def _shade(normal: np.ndarray) -> np.ndarray:
    """Fixed Lambertian shading factor of outward normals ``[..., 3]`` (constant light)."""
    return 0.6 + 0.4 * np.maximum(normal @ SUN, 0.0)


class Shader:
    """Colours the pixels of an image from their nearest hits.

    Args:
        K: ``[3, 3]`` intrinsics.
        rays: ``[3, tiles, lanes]`` camera rays K^-1 [u, v, 1] of the pixels, tile-major (z = 1).
        texture_seed: seed of the noise tiles and of the hue direction.
    """

    def __init__(self, K: np.ndarray, rays: np.ndarray, texture_seed: int) -> None:
        ray_sq = np.sum(rays.astype(np.float64) ** 2, 0)
        self.ray_sq = ray_sq.astype(np.float32)
        self.min_cos = (0.03 * np.sqrt(ray_sq)).astype(np.float32)
        self.tile_a, self.tile_b = noise_tiles(texture_seed)
        self.chroma = chroma(texture_seed)
        self.fade_slope = (OCTAVE_WAVELENGTHS / (FADE_END - FADE_START)).astype(np.float32)
        # focal (px), texels per metre of tile A, texels of tile B per texel of A, fade offset.
        self.constants = np.array(
            [
                min(K[0, 0], K[1, 1]),
                TILE_SIZE / TILE_PERIODS[0],
                TILE_PERIODS[0] / TILE_PERIODS[1],
                FADE_START / (FADE_END - FADE_START),
            ],
            dtype=np.float32,
        )

    @staticmethod
    def surface_table(vis: dict[str, np.ndarray], centre: np.ndarray) -> np.ndarray:
        """Per surface: texture frame, colour and shading, ``[2 + 3 n, 12]`` float32.

        Columns: ex ez a b m0 m2 rgb(3) shade_mid shade_half contrast. With p1 = e1.d, p2 = e2.d
        (e1 = (ex, ez), e2 = (-ez, ex) horizontal) and py = d_y, a pixel at ray parameter t has
        (u, v) = t (p2, py) + (a, b) on faces across e1 (m0 = 1), t (p1, py) + (a, b) on faces across
        e2 and t (p1, p2) + (a, b) on tops and the ground (m2 = 1); its normal axis is the remaining
        component. Offsets are reduced modulo the texture period. Row 0 is the ground (e1 = x), row 1
        the backdrop (cylindrical coordinates, computed per pixel), then per box the faces across e1,
        across e2 and the top. Shading is shade_mid - shade_half sign(N.d): the face a pixel sees has
        outward normal -sign(N.d) N.
        """
        b = vis["boxes"]
        n = b.shape[0]
        table = np.zeros((2 + 3 * n, _COLUMNS))
        up = np.array([0.0, -1.0, 0.0])
        table[0] = [1, 0, centre[0], centre[2], 0, 1, *GROUND_COLOUR, _shade(up), 0.0, GROUND_CONTRAST]
        table[1, _RGB:] = [*BACKDROP_COLOUR, 1.0, 0.0, BACKDROP_CONTRAST]
        zero, one = np.zeros(n), np.ones(n)
        axes = {
            "e1": np.stack([vis["e1"][:, 0], zero, vis["e1"][:, 1]], -1),
            "e2": np.stack([vis["e2"][:, 0], zero, vis["e2"][:, 1]], -1),
            "y": np.stack([zero, one, zero], -1),
        }
        tu, tv = b[:, _C["tu"]], b[:, _C["tv"]]
        faces = [  # (a, b, m0, m2, normal axis) for the slabs across e1, across e2, of y
            (vis["o2"] + tu, centre[1] + tv, 1.0, 0.0, "e1"),
            (vis["o1"] + tu, centre[1] + tv, 0.0, 0.0, "e2"),
            (vis["o1"] + tu, vis["o2"] + tv, 0.0, 1.0, "y"),
        ]
        for k, (off_u, off_v, m0, m2, axis) in enumerate(faces):
            rows = table[2 + k :: 3]
            plus, minus = _shade(axes[axis]), _shade(-axes[axis])
            rows[:, _EX], rows[:, _EZ] = vis["e1"][:, 0], vis["e1"][:, 1]
            rows[:, _OFF_U], rows[:, _OFF_V], rows[:, _M0], rows[:, _M2] = off_u, off_v, m0, m2
            rows[:, _RGB : _RGB + 3] = b[:, [_C["r"], _C["g"], _C["b"]]]
            rows[:, _SHADE_MID], rows[:, _SHADE_HALF] = 0.5 * (plus + minus), 0.5 * (plus - minus)
            rows[:, _CONTRAST] = b[:, _C["contrast"]]
        table[:, [_OFF_U, _OFF_V]] = np.mod(table[:, [_OFF_U, _OFF_V]], TILE_PERIODS[0])
        return table.astype(np.float32)

    def shade(
        self,
        d: np.ndarray,
        t: np.ndarray,
        surface: np.ndarray,
        table: np.ndarray,
        centre: np.ndarray,
        backdrop_centre: np.ndarray,
        backdrop_radius: float,
        tiles_x: int,
        side: int,
        image: np.ndarray,
        depth: np.ndarray,
    ) -> None:
        """RGB and depth of every pixel of the image.

        Args:
            d: ``[3, tiles, lanes]`` float32 world ray directions (camera z = 1), tile-major.
            t: ``[tiles, lanes]`` float32 ray parameter (camera z) of each pixel's surface.
            surface: ``[tiles, lanes]`` int32 its row in ``table``.
            table: ``[rows, 12]`` float32 :meth:`surface_table`.
            centre: ``[3]`` world camera centre.
            backdrop_centre: ``[2]`` world (x, z) of the backdrop cylinder's axis.
            backdrop_radius: its radius (m).
            tiles_x: tiles per row of the image.
            side: pixels per tile side (lanes = side^2).
            image: ``[H, W, 3]`` uint8 output.
            depth: ``[H, W]`` float32 output camera-z depth (m).
        """
        backdrop = np.array(
            [
                centre[0] - backdrop_centre[0],
                centre[2] - backdrop_centre[1],
                backdrop_radius,
                centre[1],
                TILE_PERIODS[0],
            ],
            dtype=np.float32,
        )
        shade_pixels(
            d,
            t,
            surface,
            table,
            self.ray_sq,
            self.min_cos,
            self.tile_a,
            self.tile_b,
            self.fade_slope,
            self.chroma,
            self.constants,
            backdrop,
            tiles_x,
            side,
            image,
            depth,
        )
