"""How a synthetic sequence's camera varies from seed to seed: its response and its intrinsics.

The renderer's colours are what a surface reflects; a real camera adds its own response. A
:class:`CameraResponse` is drawn once per sequence (so that a surface point keeps its grey level
from frame to frame, as auto-exposure settled on a scene keeps it) and applied to every rendered
frame, in this order:

1. grey with probability 1/2: every channel the luma 0.299 R + 0.587 G + 0.114 B (KITTI's
   odometry camera 0 is grey);
2. contrast about a fixed pivot grey: x -> p + c (x - p), c in [1, 2] (KITTI's frames have 1.5-2
   times the rendered frames' standard deviation of grey level, at the same mean);
3. exposure gain, log-uniform in [0.75, 1.5];
4. gamma, log-uniform in [0.7, 1.3]: x -> 255 (x / 255)^gamma;
5. vignetting, a cos^4-like fall-off to 1 - v at the image corners, v in [0, 0.35];
6. sensor noise, Gaussian with sigma in [0, 3] grey levels, drawn afresh for every frame.

The intrinsics vary as lenses do: both focal lengths scaled by one factor in [0.85, 1.15] and the
principal point moved by up to 3 % of the width and 5 % of the height from the centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CameraResponse", "varied_intrinsics"]

_LUMA = np.array([0.299, 0.587, 0.114])
_PIVOT = 100.0  # grey level that contrast keeps; the rendered frames' mean is about 90


@dataclass(frozen=True)
class CameraResponse:
    """One sequence's camera response (see the module docstring for the order and the ranges).

    Attributes:
        grey: replace colour by luma.
        contrast: gain about the pivot grey level 100.
        gain: exposure gain.
        gamma: exponent on the [0, 1] grey level.
        vignetting: darkening at the image corners (0: none).
        noise: standard deviation of the per-frame Gaussian noise (grey levels).
        seed: the sequence's seed, which also seeds the per-frame noise.
    """

    grey: bool
    contrast: float
    gain: float
    gamma: float
    vignetting: float
    noise: float
    seed: int

    @classmethod
    def sample(cls, seed: int) -> CameraResponse:
        """The response of the sequence ``seed``, a function of the seed alone."""
        rng = np.random.default_rng([int(seed), 0xCA3E])
        draws = rng.random(6)
        return cls(
            grey=bool(draws[0] < 0.5),
            contrast=float(1.0 + draws[1]),
            gain=float(np.exp(np.log(0.75) + draws[2] * np.log(1.5 / 0.75))),
            gamma=float(np.exp(np.log(0.7) + draws[3] * np.log(1.3 / 0.7))),
            vignetting=float(0.35 * draws[4]),
            noise=float(3.0 * draws[5]),
            seed=int(seed),
        )

    def apply(self, image: np.ndarray, index: int) -> np.ndarray:
        """Frame ``index`` as this camera records it: uint8 ``[H, W, 3]`` in, uint8 ``[H, W, 3]`` out."""
        x = image.astype(np.float64)
        if self.grey:
            x = np.repeat((x @ _LUMA)[..., None], 3, axis=-1)
        x = _PIVOT + self.contrast * (x - _PIVOT)
        x = 255.0 * (np.clip(self.gain * x, 0.0, 255.0) / 255.0) ** self.gamma
        if self.vignetting > 0.0:
            x *= _vignette(*image.shape[:2], self.vignetting)[..., None]
        if self.noise > 0.0:
            rng = np.random.default_rng([self.seed, int(index), 0x0015E])
            x += (
                rng.normal(0.0, self.noise, x.shape[:2])[..., None]
                if self.grey
                else rng.normal(0.0, self.noise, x.shape)
            )
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _vignette(height: int, width: int, strength: float) -> np.ndarray:
    """``[H, W]`` factor: 1 at the centre, ``1 - strength`` at the corners, smooth (cos^4 of a
    pseudo field angle)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    r2 = ((u - 0.5 * (width - 1)) / (0.5 * width)) ** 2 + ((v - 0.5 * (height - 1)) / (0.5 * width)) ** 2
    corner = 1.0 + (height / width) ** 2
    falloff = np.cos(np.arctan(np.sqrt(r2))) ** 4
    corner_falloff = np.cos(np.arctan(np.sqrt(corner))) ** 4
    return 1.0 - strength * (1.0 - falloff) / (1.0 - corner_falloff)


def varied_intrinsics(K: np.ndarray, seed: int, height: int, width: int) -> np.ndarray:
    """``K`` ``[3, 3]`` with the focal lengths and principal point of the sequence ``seed``'s lens."""
    rng = np.random.default_rng([int(seed), 0x1E45])
    draws = rng.random(3)
    out = np.array(K, dtype=np.float64)
    out[0, 0] *= 0.85 + 0.3 * draws[0]
    out[1, 1] *= 0.85 + 0.3 * draws[0]
    out[0, 2] += 0.03 * width * (2.0 * draws[1] - 1.0)
    out[1, 2] += 0.05 * height * (2.0 * draws[2] - 1.0)
    return out
