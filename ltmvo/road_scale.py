"""Metric steps for a stream of monocular poses, from the road and the camera's known height.

Monocular VO gives each frame's motion up to a scale that drifts. A road camera mounted ``h``
metres above a flat road measures each step in metres from the road's homography
(:func:`ltmvo.geometry.road_plane.road_step`, with the estimate's rotation and translation
direction): :class:`RoadScale` replaces each estimated translation t by that step times t / |t|.
The step is per frame, so a drifting scale is corrected as well as fixed to metres; the ratio of
the road's step to the estimate's, over the frames so far (median), gives the metres per unit of
the estimate's depth. Only frames t-1 and t are used, so the stream stays causal. The road's
normal is the constructor's (default a level road, +y) or each step's: a camera mounted with a
tilt, or a road that is not level under it, needs it (predict takes it from the model's depth).

Where the road shows no step (no texture in the window, a car ahead filling it, a still camera),
the frame keeps its own translation times that median ratio (1 before any frame found one), and
is counted in :attr:`RoadScale.fallbacks`.

Pose convention: T_{t-1->t} maps points of camera t-1 to camera t, as 6-vectors (rx, ry, rz, tx,
ty, tz), the axis-angle rotation and the translation (:func:`ltmvo.geometry.se3_numpy.from_vec`),
:class:`~ltmvo.agent.StreamingVO`'s actions.
"""

from __future__ import annotations

import math
import statistics

import cv2
import numpy as np
import torch

from ltmvo.errors import ShapeError
from ltmvo.geometry import se3_numpy
from ltmvo.geometry.road_plane import RoadSearch, RoadStep, road_step

__all__ = ["RoadScale", "grey"]


class RoadScale:
    """Per-frame metric steps of a pose stream, from the road plane.

    Args:
        camera_height_m: the camera's height above the road, metres (KITTI: 1.65).
        search: the road search's grids and window (default :class:`RoadSearch`'s).
        normal: ``[3]`` the road's unit normal in the camera, towards the road; default +y (a
            level camera; x right, y down, z forward).

    Attributes:
        steps: per frame after the first, the :class:`~ltmvo.geometry.road_plane.RoadStep`.
        ratios: per frame after the first, the road's step over the estimate's (NaN where none).
        fallbacks: frames that kept their own translation times the running ratio.

    Example:
        >>> scale = RoadScale(1.65)
        >>> scale.metres_per_unit
        nan
    """

    def __init__(
        self, camera_height_m: float, search: RoadSearch | None = None, normal: np.ndarray | None = None
    ) -> None:
        if not (math.isfinite(camera_height_m) and camera_height_m > 0):
            raise ValueError(f"camera_height_m: expected a positive number of metres, got {camera_height_m!r}")
        self.camera_height_m = camera_height_m
        self.search = RoadSearch() if search is None else search
        self.normal = None if normal is None else torch.as_tensor(normal, dtype=torch.float32)
        self.steps: list[RoadStep] = []
        self.ratios: list[float] = []
        self.fallbacks = 0
        self._previous: torch.Tensor | None = None

    @property
    def metres_per_unit(self) -> float:
        """The median ratio of the road's steps to the estimate's so far (NaN before any)."""
        found = [r for r in self.ratios if math.isfinite(r)]
        return statistics.median(found) if found else math.nan

    def reset(self, image: np.ndarray) -> None:
        """Start a new stream at ``image`` (``[H, W]`` grey or ``[H, W, 3]`` RGB, any range)."""
        self.steps, self.ratios, self.fallbacks = [], [], 0
        self._previous = grey(image)

    def step(self, image: np.ndarray, K: np.ndarray, pose: np.ndarray, normal: np.ndarray | None = None) -> np.ndarray:
        """The metric T_{t-1->t} for the next frame.

        Args:
            image: frame t, as the one given to :meth:`reset` (same size).
            K: ``[3, 3]`` intrinsics in pixels of ``image``.
            pose: ``[6]`` the estimate's T_{t-1->t}, (rx, ry, rz, tx, ty, tz).
            normal: ``[3]`` the road's unit normal in camera t-1 for this step (from the depth of
                the frames so far, say); default the constructor's.

        Returns:
            float32 ``[6]``: ``pose`` with its translation in metres.
        """
        if self._previous is None:
            raise RuntimeError("step: the stream has not started; call reset(first frame) first")
        current = grey(image)
        if current.shape != self._previous.shape:
            first = list(self._previous.shape)
            raise ShapeError(f"image: expected the size of the first frame {first}, got {list(current.shape)}")
        T = se3_numpy.from_vec(np.asarray(pose, dtype=np.float64))
        t = T[:3, 3]
        found = road_step(
            self._previous,
            current,
            torch.as_tensor(K, dtype=torch.float32),
            torch.as_tensor(T[:3, :3], dtype=torch.float32),
            torch.as_tensor(t, dtype=torch.float32),
            self.camera_height_m,
            normal=self.normal if normal is None else torch.as_tensor(normal, dtype=torch.float32),
            search=self.search,
        )
        self._previous = current
        self.steps.append(found)
        length = float(np.linalg.norm(t))
        ratio = found.step_m / length if math.isfinite(found.step_m) and length > 0 else math.nan
        if not math.isfinite(ratio):
            self.fallbacks += 1
            running = self.metres_per_unit
            ratio_used = running if math.isfinite(running) else 1.0
        else:
            ratio_used = ratio
        self.ratios.append(ratio)
        T[:3, 3] = t * ratio_used
        return se3_numpy.to_vec(T).astype(np.float32)


def grey(image: np.ndarray) -> torch.Tensor:
    """``[H, W]`` or ``[H, W, 3]`` (RGB) array -> ``[H, W]`` float32 grey tensor, in its range."""
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] == 3:
        array = cv2.cvtColor(array.astype(np.float32), cv2.COLOR_RGB2GRAY)
    if array.ndim != 2:
        raise ShapeError(f"image: expected [H, W] or [H, W, 3], got {list(array.shape)}")
    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))
