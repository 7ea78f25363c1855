"""Band-limited, periodic colour-noise textures: the surfaces of the flying-shapes layers.

Each tile is three channels of noise synthesised in the Fourier domain: white noise shaped by a
power-law amplitude spectrum ``f^-beta`` between a lowest frequency of 2 cycles per tile and a soft
cut-off ``f_c``, sharpened by a ``tanh`` and band-limited again, then scaled to zero mean and unit
standard deviation per channel. No energy lies above :data:`MAX_FREQUENCY` cycles per texel, so
bilinear sampling at up to :data:`MAX_TEXELS_PER_PIXEL` texels per pixel neither aliases nor
flickers, and a tile wraps around seamlessly (sample it with ``cv2.BORDER_WRAP``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAX_FREQUENCY", "MAX_TEXELS_PER_PIXEL", "texture_bank", "tile_size"]

MAX_FREQUENCY = 0.2
"""No tile has energy above this frequency (cycles per texel): wavelengths of 5 texels or more."""

MAX_TEXELS_PER_PIXEL = 2.0
"""The densest sampling the layers use; the finest wavelength in an image is 5 / 2 = 2.5 px."""


def tile_size(height: int, width: int) -> int:
    """Side of the square tiles for ``height`` x ``width`` images: a power of two in [128, 512]."""
    side = 1 << max(0, int(np.ceil(np.log2(max(height, width)))))
    return int(min(512, max(128, side)))


def texture_bank(count: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` random tiles of ``size`` x ``size`` texels.

    Args:
        count: tiles.
        size: side in texels (even).
        rng: the random source (the bank is a function of its state).

    Returns:
        ``[count, size, size, 4]`` float32: three noise channels (zero mean, unit standard deviation)
        and a fourth of ones (the opacity the background layer is drawn with).
    """
    if count < 1:
        raise ValueError(f"count: expected >= 1, got {count}")
    if size < 8 or size % 2:
        raise ValueError(f"size: expected an even number >= 8, got {size}")
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    radius = np.hypot(fy, fx)
    band = (radius >= 2.0 / size) & (radius <= MAX_FREQUENCY)
    tiles = np.empty((count, size, size, 4), dtype=np.float32)
    tiles[..., 3] = 1.0
    for k in range(count):
        beta = rng.uniform(0.5, 1.2)  # steeper: smoother surfaces
        cutoff = rng.uniform(0.1, MAX_FREQUENCY)
        spectrum = np.where(band, np.maximum(radius, 1e-9) ** -beta * np.exp(-((radius / cutoff) ** 4)), 0.0)
        noise = np.fft.irfft2(np.fft.rfft2(rng.standard_normal((3, size, size))) * spectrum, s=(size, size))
        noise = _standardised(noise)
        # a tanh flattens the extremes into plateaus with sharper transitions between them;
        # filtering again keeps the band limit
        gain = rng.uniform(0.3, 3.0)
        noise = np.fft.irfft2(np.fft.rfft2(np.tanh(gain * noise)) * band, s=(size, size))
        tiles[k, ..., :3] = _standardised(noise).transpose(1, 2, 0)
    return tiles


def _standardised(x: np.ndarray) -> np.ndarray:
    """Per channel (first axis) zero mean and unit standard deviation."""
    x = x - x.mean(axis=(1, 2), keepdims=True)
    return x / np.maximum(x.std(axis=(1, 2), keepdims=True), 1e-12)
