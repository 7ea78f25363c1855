"""The built-in synthetic source: textured street scenes rendered along driving-like paths.

Each seed is one sequence: a 10 Hz path (:mod:`envs.sources.synthetic.path`), the street along it
(:mod:`envs.sources.synthetic.scene`) and a ray caster (:mod:`envs.sources.synthetic.render`).
Frames are rendered on demand at any resolution with KITTI-like intrinsics and come with exact
poses and exact camera-z depth. The renderer is photometrically consistent: a surface point has
the same colour in every frame, so warping frame t+1 into frame t with the true depth and pose
reproduces frame t except where something is occluded or leaves the image.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.sources.base import Source
from envs.sources.synthetic.path import DrivingPath, PathConfig
from envs.sources.synthetic.render import Renderer
from envs.sources.synthetic.scene import StreetScene

__all__ = ["SyntheticSequence", "SyntheticSource", "SyntheticSplit", "kitti_like_intrinsics", "synthetic_split"]


def kitti_like_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI-like pinhole intrinsics for an image of ``height`` x ``width``: ``[3, 3]`` float64.

    fx = 0.58 W and fy = 1.92 H (the normalised intrinsics Monodepth2 uses for KITTI, about 41
    degrees of half field of view horizontally), principal point at the image centre
    ((W - 1) / 2, (H - 1) / 2 with pixel centres at integers).
    """
    return np.array([[0.58 * width, 0.0, 0.5 * (width - 1)], [0.0, 1.92 * height, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


class SyntheticSource(Source):
    """A rendered driving sequence with exact poses and depth, deterministic in ``seed``.

    Args:
        seed: selects the path, the scene and its textures.
        length: number of frames (10 Hz; about 8 m/s on average, so 1000 frames are ~800 m).
        height, width: image size; any size, intrinsics from :func:`kitti_like_intrinsics`.
        path_config: speeds, turns, stops, pitch and roll of the path.

    Example:
        >>> src = SyntheticSource(seed=0, length=20, height=64, width=208)
        >>> frame = src[5]
        >>> frame.image.shape, frame.pose.shape, src.depth(5).shape
        ((64, 208, 3), (4, 4), (64, 208))
    """

    def __init__(
        self,
        seed: int = 0,
        length: int = 200,
        height: int = 128,
        width: int = 416,
        *,
        path_config: PathConfig = PathConfig(),
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < 1:
            raise ValueError(f"length: expected a positive number of frames, got {length!r}")
        if int(height) < 8 or int(width) < 8:
            raise ValueError(f"height, width: expected at least 8x8 pixels, got {height}x{width}")
        self._args = (int(seed), int(length), int(height), int(width), path_config)
        self.seed = int(seed)
        self.path = DrivingPath(self.seed, int(length), path_config)
        K = kitti_like_intrinsics(int(height), int(width))
        super().__init__(
            name=f"synthetic-{self.seed:03d}",
            K=K,
            timestamps=self.path.times,
            poses=self.path.poses,
            image_size=(int(height), int(width)),
        )
        self._build()

    def _build(self) -> None:
        self.scene = StreetScene(self.path, self.seed)
        self._renderer = Renderer(self.scene, self._K, *self._image_size, texture_seed=self.seed)
        self._rendered: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    @property
    def has_depth(self) -> bool:
        return True

    @property
    def path_length(self) -> float:
        """Distance (m) the camera travels from the first to the last frame."""
        return self.path.length

    def depth(self, index: int) -> np.ndarray:
        """``[H, W]`` float32 exact camera-z depth (m) of frame ``index``."""
        return self._render(self._index(index))[1].copy()

    def _read_image(self, index: int) -> np.ndarray:
        return self._render(index)[0].copy()

    def _render(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        # Image and depth come from one ray cast; keep the last few so src[i] + depth(i) cast once.
        cached = self._rendered.get(index)
        if cached is None:
            cached = self._renderer.render(self._poses[index], float(self.path.arc[index]))
            self._rendered[index] = cached
            if len(self._rendered) > 8:
                self._rendered.popitem(last=False)
        return cached

    def __getstate__(self) -> dict[str, Any]:
        # The renderer's tables are rebuilt from the seed; pickles (vector envs, workers) stay small.
        return {"args": self._args}

    def __setstate__(self, state: dict[str, Any]) -> None:
        seed, length, height, width, config = state["args"]
        self.__init__(seed, length, height, width, path_config=config)


@dataclass(frozen=True)
class SyntheticSequence:
    """One sequence of the synthetic benchmark: a seed and a number of frames."""

    seed: int
    length: int

    def source(self, height: int = 128, width: int = 416) -> SyntheticSource:
        """The sequence rendered at ``height`` x ``width``."""
        return SyntheticSource(self.seed, self.length, height, width)


@dataclass(frozen=True)
class SyntheticSplit:
    """The fixed train/test split of the synthetic benchmark."""

    train: tuple[SyntheticSequence, ...]
    test: tuple[SyntheticSequence, ...]


def synthetic_split() -> SyntheticSplit:
    """The synthetic benchmark's split, in the spirit of KITTI odometry's 00-08 / 09-10.

    Training: seeds 0-8, 1000 frames each (about 0.7-1 km). Test: seeds 9 and 10, 1500 frames
    each (well over 1 km, so the KITTI relative errors over 100-800 m segments are defined).

    Example:
        >>> split = synthetic_split()
        >>> [s.seed for s in split.test]
        [9, 10]
    """
    return SyntheticSplit(
        train=tuple(SyntheticSequence(seed, 1000) for seed in range(9)),
        test=tuple(SyntheticSequence(seed, 1500) for seed in (9, 10)),
    )
