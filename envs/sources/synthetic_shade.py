"""Shading of the synthetic source: surface -> texture coordinates -> anti-aliased colour.

Each pixel's surface (ground, backdrop, or one face of a box) fixes its texture coordinates in
metres on that surface, (u, v), as affine functions of the ray. The two noise tiles are sampled
there bilinearly (``cv2.remap``) and each octave is weighted by how many pixels its wavelength
spans on the surface: 0 below 2 pixel footprints, 1 above 4, linear between. The footprint is
t |d|^2 / (f |N.d|) (N the surface normal), so grazing views and distant surfaces lose their fine
octaves and nothing finer than the pixel grid can carry reaches the image; what remains is a
function of the surface point and of the footprint alone, which changes little between frames.
Shading is constant Lambertian (a fixed sun, baked into each face's colour).

All per-pixel arrays are in the renderer's tile-major order; the renderer permutes the result once.
"""

from __future__ import annotations

import cv2
import numpy as np

from envs.sources.synthetic_scene import (
    BACKDROP_COLOUR,
    BACKDROP_CONTRAST,
    BOX_COLUMNS,
    GROUND_COLOUR,
    GROUND_CONTRAST,
    OCTAVE_WAVELENGTHS,
    SUN,
    TILE_PERIODS,
    TILE_SIZE,
    StreetScene,
    chroma,
    noise_tiles,
)

__all__ = ["FADE_END", "FADE_START", "Buffers", "Shader", "rotate"]

#: An octave is off below FADE_START pixels per wavelength and fully on above FADE_END.
FADE_START, FADE_END = 2.0, 4.0
_C = {name: i for i, name in enumerate(BOX_COLUMNS)}
# Columns of the per-surface table (see Shader.surface_table).
_EX, _EZ, _OFF_U, _OFF_V, _M0, _M2, _RGB, _SHADE_MID, _SHADE_HALF, _CONTRAST = 0, 1, 2, 3, 4, 5, 6, 9, 10, 11
_COLUMNS = 12


class Buffers:
    """Reusable scratch arrays by name: ``get(name, shape, dtype)`` returns a view of a kept array.

    NumPy allocates a new array per operation unless given ``out=``; at these sizes that costs
    more than the arithmetic, so the renderer's hot paths write into these.
    """

    def __init__(self) -> None:
        self._store: dict[tuple[str, np.dtype], np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: type = np.float32) -> np.ndarray:
        size = 1
        for s in shape:
            size *= int(s)
        key = (name, np.dtype(dtype))
        buf = self._store.get(key)
        if buf is None or buf.size < size:
            buf = np.empty(max(size, int(size * 1.3) + 16), dtype=dtype)
            self._store[key] = buf
        return buf[:size].reshape(shape)


def rotate(rot: np.ndarray, vectors: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """``rot @ vectors`` for ``[3, 3]`` and ``[3, N]`` float32, written into ``out`` ``[3, N]``.

    Spelled out as 9 multiply-adds: a 3-row BLAS product is slower than that here, and threaded
    BLAS contends with the other processes of a busy machine.
    """
    r = rot.astype(np.float32)
    for i in range(3):
        np.multiply(vectors[0], r[i, 0], out=out[i])
        for j in (1, 2):
            np.multiply(vectors[j], r[i, j], out=tmp)
            out[i] += tmp
    return out


def _shade(normal: np.ndarray) -> np.ndarray:
    """Fixed Lambertian shading factor of outward normals ``[..., 3]`` (constant light)."""
    return 0.6 + 0.4 * np.maximum(normal @ SUN, 0.0)


class Shader:
    """Colours a fixed set of pixels (a strip of the image).

    Args:
        K: ``[3, 3]`` intrinsics.
        rays: ``[3, P]`` camera rays K^-1 [u, v, 1] of the pixels to shade (z = 1).
        texture_seed: seed of the noise tiles and of the hue direction.
    """

    def __init__(self, K: np.ndarray, rays: np.ndarray, texture_seed: int) -> None:
        ray_sq = np.sum(rays.astype(np.float64) ** 2, 0)
        self.ray_sq = ray_sq.astype(np.float32)
        self.min_cos = (0.03 * np.sqrt(ray_sq)).astype(np.float32)
        self.focal = np.float32(min(K[0, 0], K[1, 1]))
        self.tile_a, self.tile_b = noise_tiles(texture_seed)
        self.chroma = chroma(texture_seed)
        self.texels_per_metre = np.float32(TILE_SIZE / TILE_PERIODS[0])
        self.b_per_a = np.float32(TILE_PERIODS[0] / TILE_PERIODS[1])
        self.fade_slope = (OCTAVE_WAVELENGTHS / (FADE_END - FADE_START)).astype(np.float32)
        self.fade_offset = np.float32(FADE_START / (FADE_END - FADE_START))
        self.buffers = Buffers()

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

    def shade(self, d: np.ndarray, centre: np.ndarray, depth: np.ndarray, row: np.ndarray, table: np.ndarray,
              scene: StreetScene, out: np.ndarray) -> None:
        """RGB of every pixel into ``out`` ``[P, 3]`` uint8.

        Args:
            d: ``[3, P]`` world ray directions (camera z = 1).
            centre: ``[3]`` camera centre.
            depth: ``[P]`` ray parameter (camera z) of each pixel's surface.
            row: ``[P]`` its row in ``table``.
            table: ``[12, rows]`` the transposed :meth:`surface_table`.
            scene: the scene (for the backdrop cylinder).
            out: ``[P, 3]`` uint8 output.
        """
        buf = self.buffers
        n = depth.size
        f32 = np.float32
        dx, dy, dz = d
        g = buf.get("g", (_COLUMNS, n))
        for j in range(_COLUMNS):
            np.take(table[j], row, out=g[j], mode="clip")
        tmp = buf.get("tmp", (n,))
        p1 = np.multiply(g[_EX], dx, out=buf.get("p1", (n,)))
        np.multiply(g[_EZ], dz, out=tmp)
        p1 += tmp
        p2 = np.multiply(g[_EX], dz, out=buf.get("p2", (n,)))
        np.multiply(g[_EZ], dx, out=tmp)
        p2 -= tmp
        # u = p1 + m0 (p2 - p1); v = py + m2 (p2 - py); N.d = p2 - m0 (p2 - p1) - m2 (p2 - py).
        diff_u = np.subtract(p2, p1, out=buf.get("du", (n,)))
        diff_v = np.subtract(p2, dy, out=buf.get("dv", (n,)))
        u = np.multiply(g[_M0], diff_u, out=buf.get("u", (n,)))
        nd = np.subtract(p2, u, out=buf.get("nd", (n,)))
        u += p1
        v = np.multiply(g[_M2], diff_v, out=buf.get("v", (n,)))
        nd -= v
        v += dy
        u *= depth
        u += g[_OFF_U]
        v *= depth
        v += g[_OFF_V]
        back = np.flatnonzero(np.equal(row, 1, out=buf.get("isback", (n,), np.bool_)))
        if back.size:
            # The backdrop cylinder: u is arc length around its axis, v the height, N radial.
            tb = depth[back]
            px = f32(centre[0] - scene.backdrop_centre[0]) + tb * dx[back]
            pz = f32(centre[2] - scene.backdrop_centre[1]) + tb * dz[back]
            radius = f32(scene.backdrop_radius)
            u[back] = np.mod(radius * np.arctan2(px, pz), f32(TILE_PERIODS[0]))
            v[back] = f32(centre[1]) + tb * dy[back]
            nd[back] = (px * dx[back] + pz * dz[back]) / radius

        # Pixels per metre on the surface, f |N.d| / (t |d|^2), grazing angles clamped.
        per_metre = np.abs(nd, out=buf.get("pm", (n,)))
        np.maximum(per_metre, self.min_cos, out=per_metre)
        per_metre *= self.focal
        np.multiply(depth, self.ray_sq, out=tmp)
        per_metre /= tmp
        # Texel coordinates wrapped into [0, 512): remap's own wrap-around is a slow path.
        shape2d = (n // 64, 64)
        sampled = []
        for tile, scale in ((self.tile_a, self.texels_per_metre), (self.tile_b, self.b_per_a)):
            maps = []
            for src in (u, v):
                a = np.multiply(src, scale, out=buf.get(f"a{len(maps)}", (n,)))
                np.multiply(a, f32(1.0 / TILE_SIZE), out=tmp)
                np.floor(tmp, out=tmp)
                tmp *= f32(TILE_SIZE)
                a -= tmp
                maps.append(a)
            sampled.append(cv2.remap(tile, maps[0].reshape(shape2d), maps[1].reshape(shape2d), cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_WRAP))
            u, v = maps  # tile B's texels are 4x finer: scale tile A's wrapped coordinates
        sampled_a, sampled_b = sampled
        lum = buf.get("lum", shape2d)
        hue = buf.get("hue", shape2d)
        weight = buf.get("w", shape2d)
        per_metre = per_metre.reshape(shape2d)
        for k in range(8):
            np.multiply(per_metre, self.fade_slope[k], out=weight)
            weight -= self.fade_offset
            np.clip(weight, 0.0, 1.0, out=weight)
            weight *= (sampled_a if k < 4 else sampled_b)[..., k % 4]
            if k == 0:
                np.copyto(lum, weight)
                np.copyto(hue, weight)
            else:
                lum += weight
                if k == 1:
                    hue += weight
        lum, hue = lum.reshape(n), hue.reshape(n)
        shade = np.sign(nd, out=buf.get("shade", (n,)))
        shade *= g[_SHADE_HALF]
        np.subtract(g[_SHADE_MID], shade, out=shade)
        colour = buf.get("ch", (n,))
        for c in range(3):
            np.multiply(hue, self.chroma[c], out=colour)
            colour += lum
            colour *= g[_CONTRAST]
            colour += f32(1.0)
            colour *= g[_RGB + c]
            colour *= shade
            colour += f32(0.5)
            np.clip(colour, 0.0, 255.0, out=colour)
            np.copyto(out[:, c], colour, casting="unsafe")
