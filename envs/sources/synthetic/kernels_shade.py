"""Compiled shading of the synthetic source: texture coordinates, tile lookups, octave fades, colour.

The per-pixel half of :class:`~envs.sources.synthetic.shade.Shader` as numba kernels: one thread,
IEEE float32 arithmetic in a fixed order (no ``fastmath``). The noise tiles are sampled as
``cv2.remap(tile, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)`` samples them in OpenCV 5
on a CPU with FMA: weights from the float32 fractions (not OpenCV 4's 1/32 fixed-point table) and
one fused multiply-add per linear interpolation. Here that is an explicit ``llvm.fma``, correctly
rounded on any CPU; nothing else is contracted. See :mod:`envs.sources.synthetic.shade` for what
is computed and why.

numba's on-disk cache is invalidated by edits to this file only, so the layout of the surface
table is defined here (:data:`TABLE_COLUMNS`) and the tile layout of the inputs comes in as
arguments.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

__all__ = ["TABLE_COLUMNS", "sample_wrapped", "shade_pixels"]

#: Columns of the per-surface table, see :meth:`~envs.sources.synthetic.shade.Shader.surface_table`.
TABLE_COLUMNS = ("ex", "ez", "off_u", "off_v", "m0", "m2", "r", "g", "b", "shade_mid", "shade_half", "contrast")
_EX, _EZ, _OFF_U, _OFF_V, _M0, _M2 = (TABLE_COLUMNS.index(c) for c in ("ex", "ez", "off_u", "off_v", "m0", "m2"))
_LOOKS = TABLE_COLUMNS.index("r")  # r g b shade_mid shade_half contrast: what the colour stage needs

_ZERO = np.float32(0.0)
_ONE = np.float32(1.0)
_HALF = np.float32(0.5)
_WHITE = np.float32(255.0)
_TEXELS = np.float32(512.0)  # tile side; a power of two, so the wrap below is exact
_INV_TEXELS = np.float32(1.0 / 512.0)
_MASK = 511
_BACKDROP = 1  # its row in the surface table (row 0 is the ground)
_OCTAVES = 8


@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]  # pragma: no cover
    """a b + c in float32, rounded once (one instruction where the CPU has FMA)."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.fma(*args)

    return sig, codegen


@njit(cache=True)
def _lerp(a: np.float32, b: np.float32, w: np.float32) -> np.float32:  # pragma: no cover
    """a + w (b - a), the multiply-add rounded once."""
    return _fma(w, b - a, a)


@njit(cache=True)
def _bilinear(tile: np.ndarray, x: np.float32, y: np.float32) -> tuple:  # pragma: no cover
    """The 4 channels of ``tile`` ``[512, 512, 4]`` at texel (x, y), bilinear, wrapping around."""
    fx, fy = np.floor(x), np.floor(y)
    x0, y0 = int(fx) & _MASK, int(fy) & _MASK
    x1, y1 = (x0 + 1) & _MASK, (y0 + 1) & _MASK
    wx, wy = x - fx, y - fy
    return (
        _lerp(_lerp(tile[y0, x0, 0], tile[y0, x1, 0], wx), _lerp(tile[y1, x0, 0], tile[y1, x1, 0], wx), wy),
        _lerp(_lerp(tile[y0, x0, 1], tile[y0, x1, 1], wx), _lerp(tile[y1, x0, 1], tile[y1, x1, 1], wx), wy),
        _lerp(_lerp(tile[y0, x0, 2], tile[y0, x1, 2], wx), _lerp(tile[y1, x0, 2], tile[y1, x1, 2], wx), wy),
        _lerp(_lerp(tile[y0, x0, 3], tile[y0, x1, 3], wx), _lerp(tile[y1, x0, 3], tile[y1, x1, 3], wx), wy),
    )


@njit(cache=True)
def _wrap_texels(a: np.float32) -> np.float32:  # pragma: no cover
    """``a`` modulo 512, exactly (scaling by a power of two and flooring do not round)."""
    return a - np.floor(a * _INV_TEXELS) * _TEXELS


@njit(cache=True)
def _fade(per_metre: np.float32, slope: np.float32, offset: np.float32) -> np.float32:  # pragma: no cover
    """Weight of an octave: 0 below FADE_START pixels per wavelength, 1 above FADE_END, linear between."""
    return min(max(per_metre * slope - offset, _ZERO), _ONE)


@njit(cache=True)
def _fmod_positive(a: np.float32, period: np.float32) -> np.float32:  # pragma: no cover
    """``a`` modulo ``period`` > 0 in [0, period), as ``np.mod`` computes it in float32."""
    m = np.float32(np.fmod(a, period))
    if m < _ZERO:
        m = m + period
    return m


@njit(cache=True)
def sample_wrapped(tile: np.ndarray, x: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """The tile sampling of :func:`shade_pixels`: bilinear, wrapping around the tile's edges.

    Args:
        tile: ``[512, 512, 4]`` float32 noise tile.
        x, y: ``[n]`` float32 texel coordinates in [0, 512): column and row (texel centres at integers).
        out: ``[n, 4]`` float32 output.
    """
    for i in range(x.size):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _bilinear(tile, x[i], y[i])


@njit(cache=True, error_model="numpy")
def shade_pixels(
    d: np.ndarray,
    t: np.ndarray,
    surface: np.ndarray,
    table: np.ndarray,
    ray_sq: np.ndarray,
    min_cos: np.ndarray,
    tile_a: np.ndarray,
    tile_b: np.ndarray,
    fade_slope: np.ndarray,
    chroma: np.ndarray,
    constants: np.ndarray,
    backdrop: np.ndarray,
    tiles_x: int,
    side: int,
    image: np.ndarray,
    depth: np.ndarray,
) -> None:  # pragma: no cover
    """Colour and depth of every pixel of the image from its nearest hit.

    Per-pixel inputs are tile-major (see :mod:`envs.sources.synthetic.kernels_cast`): ``[tiles,
    side^2]``, tile ``ty * tiles_x + tx``, lane ``side ly + lx``. Each tile goes through in stages
    over its lanes, so that the arithmetic runs as vectors and only the table and texture lookups
    and the backdrop's arctangent run a pixel at a time.

    Args:
        d: ``[3, tiles, lanes]`` float32 world ray directions (camera z = 1).
        t: ``[tiles, lanes]`` float32 camera z of each pixel's surface.
        surface: ``[tiles, lanes]`` int32 its row in ``table``.
        table: ``[rows, 12]`` float32 per-surface table, columns :data:`TABLE_COLUMNS`.
        ray_sq: ``[tiles, lanes]`` float32 |K^-1 [u, v, 1]|^2.
        min_cos: ``[tiles, lanes]`` float32 smallest |N.d| a footprint is computed with (grazing views).
        tile_a, tile_b: ``[512, 512, 4]`` float32 noise tiles (octaves 0-3 and 4-7).
        fade_slope: ``[8]`` float32 wavelength / (FADE_END - FADE_START) per octave.
        chroma: ``[3]`` float32 hue direction of the two coarsest octaves.
        constants: ``[4]`` float32 focal length (px), texels per metre of tile A, texels of B per
            texel of A, FADE_START / (FADE_END - FADE_START).
        backdrop: ``[5]`` float32 camera x, z relative to the backdrop axis, its radius, the
            camera's y and the texture period (m).
        tiles_x: tiles per row of the image.
        side: pixels per tile side (lanes = side^2).
        image: ``[H, W, 3]`` uint8 output RGB; tiles beyond H rows and W columns are dropped.
        depth: ``[H, W]`` float32 output camera-z depth.
    """
    height, width = depth.shape
    lanes = t.shape[1]
    focal, scale_a, b_per_a, fade_offset = constants[0], constants[1], constants[2], constants[3]
    bx, bz, radius, cam_y, period = backdrop[0], backdrop[1], backdrop[2], backdrop[3], backdrop[4]
    tex_u = np.empty(lanes, np.float32)  # texture coordinates (m), then texels of tile A
    tex_v = np.empty(lanes, np.float32)
    nd = np.empty(lanes, np.float32)  # N.d
    per_metre = np.empty(lanes, np.float32)
    octaves = np.empty((_OCTAVES, lanes), np.float32)
    looks = np.empty((6, lanes), np.float32)
    rgb = np.empty((3, lanes), np.float32)
    for tile in range(t.shape[0]):
        backdrop_seen = False
        for i in range(lanes):  # planes: u = p1 + m0 (p2 - p1), v = py + m2 (p2 - py), N.d the rest
            s = surface[tile, i]
            tt = t[tile, i]
            dx, dy, dz = d[0, tile, i], d[1, tile, i], d[2, tile, i]
            ex, ez = table[s, _EX], table[s, _EZ]
            p1 = ex * dx + ez * dz
            p2 = ex * dz - ez * dx
            u = table[s, _M0] * (p2 - p1)
            n = p2 - u
            tex_u[i] = (u + p1) * tt + table[s, _OFF_U]
            v = table[s, _M2] * (p2 - dy)
            nd[i] = n - v
            tex_v[i] = (v + dy) * tt + table[s, _OFF_V]
            backdrop_seen |= s == _BACKDROP
            for j in range(6):  # copied per lane so that the colour stage needs no lookups
                looks[j, i] = table[s, _LOOKS + j]
        if backdrop_seen:  # the backdrop cylinder: u is arc length around its axis, v the height, N radial
            for i in range(lanes):
                if surface[tile, i] == _BACKDROP:
                    tt = t[tile, i]
                    dx, dy, dz = d[0, tile, i], d[1, tile, i], d[2, tile, i]
                    px = bx + tt * dx
                    pz = bz + tt * dz
                    tex_u[i] = _fmod_positive(radius * np.arctan2(px, pz), period)
                    tex_v[i] = cam_y + tt * dy
                    nd[i] = (px * dx + pz * dz) / radius
        for i in range(lanes):
            # Pixels per metre on the surface, f |N.d| / (t |d|^2), grazing angles clamped.
            pm = abs(nd[i])
            pm = min_cos[tile, i] if pm < min_cos[tile, i] else pm
            per_metre[i] = pm * focal / (t[tile, i] * ray_sq[tile, i])
            tex_u[i] = _wrap_texels(tex_u[i] * scale_a)
            tex_v[i] = _wrap_texels(tex_v[i] * scale_a)
        for i in range(lanes):
            octaves[0, i], octaves[1, i], octaves[2, i], octaves[3, i] = _bilinear(tile_a, tex_u[i], tex_v[i])
            # Octave 4 is the coarsest of tile B: where it is faded out, so are 5-7 (far pixels).
            if _fade(per_metre[i], fade_slope[4], fade_offset) > _ZERO:
                octaves[4, i], octaves[5, i], octaves[6, i], octaves[7, i] = _bilinear(
                    tile_b, _wrap_texels(tex_u[i] * b_per_a), _wrap_texels(tex_v[i] * b_per_a)
                )
            else:
                octaves[4, i] = octaves[5, i] = octaves[6, i] = octaves[7, i] = _ZERO
        for i in range(lanes):
            pm = per_metre[i]
            lum = _fade(pm, fade_slope[0], fade_offset) * octaves[0, i]
            lum = lum + _fade(pm, fade_slope[1], fade_offset) * octaves[1, i]
            hue = lum  # the two coarsest octaves also shift the hue
            for k in range(2, _OCTAVES):
                lum = lum + _fade(pm, fade_slope[k], fade_offset) * octaves[k, i]
            n = nd[i]
            sign = _ONE if n > _ZERO else (-_ONE if n < _ZERO else _ZERO)
            shade = looks[3, i] - sign * looks[4, i]
            contrast = looks[5, i]
            for c in range(3):
                colour = (((hue * chroma[c] + lum) * contrast + _ONE) * looks[c, i]) * shade + _HALF
                rgb[c, i] = min(max(colour, _ZERO), _WHITE)
        row0, col0 = (tile // tiles_x) * side, (tile % tiles_x) * side
        for ly in range(min(side, height - row0)):
            for lx in range(min(side, width - col0)):
                i = ly * side + lx
                r, col = row0 + ly, col0 + lx
                image[r, col, 0], image[r, col, 1], image[r, col, 2] = (
                    np.uint8(rgb[0, i]),
                    np.uint8(rgb[1, i]),
                    np.uint8(rgb[2, i]),
                )
                depth[r, col] = t[tile, i]
