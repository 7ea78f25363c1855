"""FlyingChairs' photometric augmentation: one change of brightness, contrast, colour and gamma per
image pair, applied identically to both frames, and Gaussian sensor noise drawn for each frame.

Ranges as Dosovitskiy et al. (2015, Sec. 4) give them: additive brightness with standard deviation
0.2, contrast -0.8 ... 0.4, a multiplicative colour change per channel in 0.5 ... 2, gamma 0.7 ... 1.5,
Gaussian noise with a standard deviation up to 0.04. Every change but the noise is a function of
the pixel's value alone, so the two frames stay consistent with the flow.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Photometric"]


@dataclass(frozen=True)
class Photometric:
    """One pair's photometric change.

    x -> clip(clip(colour * (0.5 + (1 + contrast)(x - 0.5)) + brightness) ** gamma + noise), noise
    drawn per pixel and frame.

    Attributes:
        brightness: added to every channel.
        contrast: the deviation from mid-grey is scaled by ``1 + contrast``.
        colour: per-channel (R, G, B) factors.
        gamma: exponent.
        noise_std: standard deviation of the per-pixel Gaussian noise (0: none).
    """

    brightness: float = 0.0
    contrast: float = 0.0
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gamma: float = 1.0
    noise_std: float = 0.0

    @classmethod
    def sample(cls, rng: np.random.Generator, *, noise: bool = True) -> Photometric:
        """A random change in FlyingChairs' ranges (colour and gamma log-uniform; ``noise=False``: none)."""
        return cls(
            brightness=float(rng.normal(0.0, 0.2)),
            contrast=float(rng.uniform(-0.8, 0.4)),
            colour=tuple(float(c) for c in np.exp(rng.uniform(np.log(0.5), np.log(2.0), 3))),
            gamma=float(np.exp(rng.uniform(np.log(0.7), np.log(1.5)))),
            noise_std=float(rng.uniform(0.0, 0.04)) if noise else 0.0,
        )

    def apply(self, frames: np.ndarray, unit_noise: np.ndarray | None = None) -> np.ndarray:
        """Change ``frames`` in place and return them.

        Args:
            frames: ``[F, H, W, 3]`` float32 RGB (any range; clipped to [0, 1]).
            unit_noise: ``[F, H, W, 3]`` standard-normal values, scaled by ``noise_std`` (``None``: no noise).

        Returns:
            ``frames``, in [0, 1].
        """
        scale = (1.0 + self.contrast) * np.asarray(self.colour, dtype=np.float32)
        offset = np.asarray(self.colour, dtype=np.float32) * 0.5 * (1.0 - (1.0 + self.contrast)) + self.brightness
        frames *= scale
        frames += offset
        np.clip(frames, 0.0, 1.0, out=frames)
        if self.gamma != 1.0:
            shape = frames.shape
            flat = frames.reshape(-1, shape[-2], shape[-1])
            frames[...] = cv2.pow(flat, self.gamma).reshape(shape)
        if unit_noise is not None and self.noise_std > 0:
            frames += self.noise_std * unit_noise
            np.clip(frames, 0.0, 1.0, out=frames)
        return frames
