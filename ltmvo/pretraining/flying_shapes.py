"""Flying shapes: image pairs with exact dense optical flow, generated in-process.

The procedural stand-in for FlyingChairs (Dosovitskiy et al., 2015), on which FlowNet-S, the
pose encoder's starting point, was trained. A pair is a stack of layers composited in depth order:

- a background: a periodic, band-limited colour-noise tile (:mod:`.textures`), rotated and scaled
  onto the image, moved by an affine motion that zooms about a random focus of expansion (mostly
  forward, as a car drives), rotates a little and translates;
- 2-8 foreground shapes (ellipses, convex polygons, star-shaped polygons) with their own
  textures and colours, each moved by the background's motion followed by its own affine motion
  about its centre (FlyingChairs moves each chair relative to the background).

Both frames are rendered the same way: every output pixel inverse-maps to the layer's texture
and opacity through an exact affine map (``cv2.warpAffine``, bilinear), so the flow of every layer
is the analytic displacement of its affine motion, and sampling frame 2 at p + F(p) reproduces
frame 1 up to interpolation wherever frame 1's layer is visible in both frames. Then FlyingChairs'
photometric augmentation (:class:`~ltmvo.pretraining.photometric.Photometric`) changes both frames
alike.

Conventions:
    images ``[3, H, W]`` float32 in [0, 1] (``[B, 3, H, W]`` batched); flow ``[2, H, W]`` (u, v) in
    pixels: frame-1 pixel p = (u, v) (column, row, centres at integers) moves to p + F(p) in
    frame 2; valid ``[1, H, W]`` bool: False where the pixel is occluded in frame 2, leaves the
    image, or lies on a layer edge in either frame (its colour mixes two layers).

Displacements, with s = W / 128 (they scale linearly with the width; at 64 x 128, s = 1):
    background translation log-uniform in [0.4, 6] s px, in a uniform direction; zoom whose
    radial displacement at W/2 from the focus is log-uniform in [0.3, 6] s px, expanding with
    probability 0.8; rotation displacing W/2 from the focus by up to 1 s px; the focus uniform in
    the central half of the image. Shapes add a translation log-uniform in [0.4, 8] s px, a
    rotation of up to 0.1 rad and a scale change of up to 8 %. Semi-axes are 0.08-0.35 of the
    shorter image side, centres uniform over the image and 10 % beyond. At 64 x 128 the flow
    magnitude over all pixels then has its 5th, 50th, 95th and 99th percentiles at 0.5, 2.5, 6.4
    and 8.6 px (256 pairs).

Textures: a layer samples its tile at 1-2 texels per pixel, so its finest wavelength in the image
is 2.5-5 px; colours are a random affine mix of the tile's three noise channels.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
import torch

from ltmvo.pretraining.arguments import check_index, check_integers, check_split, is_integer
from ltmvo.pretraining.layers import draw_frame, flow_and_validity
from ltmvo.pretraining.photometric import Photometric
from ltmvo.pretraining.scene import sample_scene
from ltmvo.pretraining.textures import texture_bank, tile_size

__all__ = ["GENERATOR_VERSION", "FlowPair", "FlyingShapes"]

GENERATOR_VERSION = 1
"""Changes whenever the same seed and index would give a different pair (caches key on it)."""

Split = Literal["train", "held_out"]
_SPLITS = {"train": 0, "held_out": 1}
_MAX_SHAPES = 16
# A frame's Gaussian noise is a random crop of one standard-normal field drawn with the texture bank,
# this much larger than a frame: fresh noise for every frame would cost more than drawing the frame.
_NOISE_MARGIN = 32


class FlowPair(NamedTuple):
    """Two frames and the flow from the first to the second.

    Attributes:
        image1: ``[3, H, W]`` (or ``[B, 3, H, W]``) float32 in [0, 1], frame 1.
        image2: frame 2, likewise.
        flow: ``[2, H, W]`` (or ``[B, 2, H, W]``) float32 (u, v) in pixels: p -> p + flow(p).
        valid: ``[1, H, W]`` (or ``[B, 1, H, W]``) bool, frame-1 pixels seen unmixed in both frames.
    """

    image1: torch.Tensor
    image2: torch.Tensor
    flow: torch.Tensor
    valid: torch.Tensor


class FlyingShapes:
    """An indexable source of flying-shapes pairs; pair ``i`` is a function of (seed, split, i).

    Args:
        height: H in pixels (>= 4).
        width: W in pixels (>= 4).
        seed: non-negative integer; it also draws the texture bank.
        split: ``"train"`` or ``"held_out"``: disjoint streams (and banks) for the same seed.
        shapes: ``(min, max)`` foreground shapes per pair, 0 <= min <= max <= 16.
        augment: apply FlyingChairs' photometric augmentation.
        noise: with ``augment``, add its Gaussian noise (off: every other change stays).
        textures: tiles in the texture bank.
        length: ``len(self)``, the number of indices.

    Example:
        >>> pair = FlyingShapes(64, 128, seed=0)[0]
        >>> pair.image1.shape, pair.flow.shape, pair.valid.dtype
        (torch.Size([3, 64, 128]), torch.Size([2, 64, 128]), torch.bool)
    """

    def __init__(
        self,
        height: int,
        width: int,
        *,
        seed: int = 0,
        split: Split = "train",
        shapes: tuple[int, int] = (2, 8),
        augment: bool = True,
        noise: bool = True,
        textures: int = 32,
        length: int = 1_000_000,
    ) -> None:
        sizes = (("height", height, 4), ("width", width, 4), ("textures", textures, 1), ("length", length, 1))
        check_integers((*sizes, ("seed", seed, 0)))
        check_split(split, _SPLITS)
        if (
            not isinstance(shapes, Sequence)
            or len(shapes) != 2
            or not all(is_integer(n) for n in shapes)
            or not 0 <= shapes[0] <= shapes[1] <= _MAX_SHAPES
        ):
            raise ValueError(f"shapes: expected (min, max) with 0 <= min <= max <= {_MAX_SHAPES}, got {shapes!r}")
        self.height, self.width = int(height), int(width)
        self.seed, self.split = int(seed), split
        self.shapes = (int(shapes[0]), int(shapes[1]))
        self.augment, self.noise = bool(augment), bool(noise)
        self.length = int(length)
        bank_rng = np.random.default_rng([self.seed, _SPLITS[split]])
        self._tiles = texture_bank(textures, tile_size(self.height, self.width), bank_rng)
        self._unit_noise = bank_rng.standard_normal(
            (self.height + _NOISE_MARGIN, self.width + _NOISE_MARGIN, 3), dtype=np.float32
        )
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        self._grid = (u, v)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> FlowPair:
        pair = self.batch([index])
        return FlowPair(*(x[0] for x in pair))

    def batch(self, indices: Sequence[int]) -> FlowPair:
        """Pairs ``indices`` stacked: ``image1`` ``[B, 3, H, W]`` etc., each as ``self[i]``."""
        if len(indices) == 0:
            raise ValueError("indices: expected at least one index")
        h, w = self.height, self.width
        frames = np.empty((len(indices), 2, h, w, 3), np.float32)
        flows = np.empty((len(indices), h, w, 2), np.float32)
        valid = np.empty((len(indices), h, w), bool)
        for k, index in enumerate(indices):
            valid[k] = self._render(check_index(index, self.length), frames[k], flows[k])
        images = torch.from_numpy(frames).permute(1, 0, 4, 2, 3)
        return FlowPair(
            images[0].contiguous(),
            images[1].contiguous(),
            torch.from_numpy(flows).permute(0, 3, 1, 2).contiguous(),
            torch.from_numpy(valid)[:, None],
        )

    def _render(self, index: int, frames: np.ndarray, flow: np.ndarray) -> np.ndarray:
        """Draw pair ``index`` into ``frames`` ``[2, H, W, 3]`` and ``flow`` ``[H, W, 2]``; returns validity."""
        rng = np.random.default_rng([self.seed, _SPLITS[self.split], index])
        layers = sample_scene(rng, self._tiles, self.height, self.width, self.shapes)
        owner1, clean1 = draw_frame(layers, 0, frames[0])
        owner2, clean2 = draw_frame(layers, 1, frames[1])
        valid = flow_and_validity(layers, (owner1, owner2), (clean1, clean2), self._grid, flow)
        if self.augment:
            photometric = Photometric.sample(rng, noise=self.noise)
            unit_noise = None
            if photometric.noise_std > 0:
                h, w = self.height, self.width
                corners = rng.integers(0, _NOISE_MARGIN + 1, size=(2, 2))
                unit_noise = np.stack([self._unit_noise[y : y + h, x : x + w] for y, x in corners])
            photometric.apply(frames, unit_noise)
        else:
            np.clip(frames, 0.0, 1.0, out=frames)
        return valid
