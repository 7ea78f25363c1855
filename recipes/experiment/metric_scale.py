"""Metric scale for predict's ``--camera-height``: every step measured on the road.

Each streamed pose is made metric as it comes (:class:`ltmvo.road_scale.RoadScale`): the road's
homography between the two frames, with the pose's rotation and direction and the camera's known
height, gives the step in metres. The search needs more pixels than the model's working size
(at 64x128 a KITTI road is a few dozen rows), so it reads the source's own frames, halved until
they are at most :data:`ROAD_MAX_HEIGHT` rows (KITTI's 376x1241: 188x620), K scaled to match.

The road's orientation in the camera comes from the model's own depth: a RANSAC plane through
the road in each frame's depth map (:func:`ltmvo.geometry.ground_plane.fit_ground_plane`; its
normal does not depend on the depth's unknown scale), and for each step the median of the
normals of the frames so far (a camera's mounting tilt is constant; one frame's plane is noisy).
DNet (Xue et al., IROS 2020) takes its ground plane from the predicted depth so. The depth maps
are scaled by the median ratio of the road's steps to the model's over the sequence.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
import torch

from envs.sources import Resized, Source, origin_frames
from ltmvo.geometry.ground_plane import fit_ground_plane
from ltmvo.geometry.road_plane import RoadSearch
from ltmvo.nn.depth_net import disp_to_depth
from ltmvo.road_scale import RoadScale

__all__ = ["MAX_STEP_PER_FRAME_M", "ROAD_MAX_HEIGHT", "RoadStream", "road_size"]

#: The road search's frames are the source's own, halved until they have at most this many rows.
ROAD_MAX_HEIGHT = 256
#: The longest step searched between consecutive frames of the source (KITTI's 10 Hz: 144 km/h);
#: a stride of k frames searches k times as far.
MAX_STEP_PER_FRAME_M = 4.0


def road_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """``(H, W)`` of the road search's frames for the source's own ``image_size``."""
    height, width = image_size
    while height > ROAD_MAX_HEIGHT:
        height, width = height // 2, width // 2
    return height, width


class RoadStream:
    """:class:`~ltmvo.road_scale.RoadScale` over one source's frames, for predict's stream.

    Args:
        source: the streamed source (at the model's working size, strided); the road is searched
            in the frames of the source under its adapters, at :func:`road_size`.
        camera_height_m: the camera's height above the road, metres (KITTI: 1.65).
        depth_range: the ``(min_depth, max_depth)`` the model's disparities map to; the
            disparity of each streamed frame (given to :meth:`reset` and :meth:`step`) gives the
            road's normal.

    Attributes:
        normals: per streamed frame, the normal of the road plane in its depth (NaN where none).
    """

    def __init__(self, source: Source, camera_height_m: float, depth_range: tuple[float, float]) -> None:
        origin, self.frames = origin_frames(source)
        size = road_size(origin.image_size)
        self.source = origin if size == origin.image_size else Resized(origin, *size)
        gap = int(np.diff(self.frames).max()) if len(self.frames) > 1 else 1
        self.scale = RoadScale(camera_height_m, RoadSearch(max_step_m=MAX_STEP_PER_FRAME_M * gap))
        self.depth_range = depth_range
        self.working_K = torch.as_tensor(source.K, dtype=torch.float64)
        self.normals: list[np.ndarray] = []
        self._components = _SortedComponents()

    @property
    def metres_per_unit(self) -> float:
        """Metres per unit of the model's depth: the median ratio of the road's steps to the model's."""
        return self.scale.metres_per_unit

    @property
    def road_normal(self) -> np.ndarray | None:
        """The median of the frames' road normals so far, normalised (None before any: a level road)."""
        median = self._components.median()
        return None if median is None else median / np.linalg.norm(median)

    def reset(self, index: int, disparity: torch.Tensor) -> None:
        """Start at frame ``index`` of the streamed source, whose disparity is ``disparity``
        (``[1, 1, H, W]`` at the working size, the depth net's finest sigmoid output)."""
        self.scale.reset(self._image(index))
        self.normals, self._components = [], _SortedComponents()
        self.observe(disparity)

    def step(self, index: int, disparity: torch.Tensor, pose: np.ndarray) -> np.ndarray:
        """The metric float32 ``[6]`` T_{t-1->t} for frame ``index`` (of disparity ``disparity``),
        from the model's ``pose``; the road's normal is the median of the frames' before it."""
        metric = self.scale.step(self._image(index), self.source.K, pose, normal=self.road_normal)
        self.observe(disparity)
        return metric

    def observe(self, disparity: torch.Tensor) -> None:
        """Add the road normal of a streamed frame's ``[1, 1, H, W]`` disparity to :attr:`normals`."""
        _, depth = disp_to_depth(disparity, *self.depth_range)
        fit = fit_ground_plane(depth[0, 0].cpu().double(), self.working_K)
        normal = fit.normal.numpy() if math.isfinite(fit.height) else np.full(3, np.nan)
        self.normals.append(normal)
        if np.isfinite(normal).all():
            self._components.add(normal)

    def describe(self, name: str) -> str:
        """One line of predict's summary."""
        pairs, kept = len(self.scale.ratios), self.scale.fallbacks
        height, width = self.source.image_size
        ratio = self.metres_per_unit
        depth = (
            f"depth x {ratio:.3f} (the median ratio of the road's steps to the model's)"
            if math.isfinite(ratio)
            else "no step found on the road: trajectory and depth keep the model's unit"
        )
        normal = self.road_normal
        plane = (
            "a level road (no road plane in the model's depth)"
            if normal is None
            else f"the road's normal from the model's depth, {math.degrees(math.atan2(normal[2], normal[1])):.1f} deg "
            f"pitch and {math.degrees(math.atan2(-normal[0], normal[1])):.1f} deg roll from the camera's down axis"
        )
        return (
            f"{name}: --camera-height {self.scale.camera_height_m:g} m: each step measured on the road "
            f"({height}x{width} frames, {plane}; {pairs - kept} of {pairs} steps found, the others the model's "
            f"times the running median ratio); {depth}"
        )

    def _image(self, index: int) -> np.ndarray:
        return self.source.image(int(self.frames[index]))


class _SortedComponents:
    """Each component of the vectors added so far, kept sorted: the per-component median of a
    stream at a cost of O(log n) to find and O(n) to shift per vector, where sorting them anew at
    every frame costs O(n log n) (an hour of 10 Hz video is 36000 frames)."""

    def __init__(self) -> None:
        self.sorted: list[list[float]] = [[], [], []]

    def add(self, vector: np.ndarray) -> None:
        for values, value in zip(self.sorted, vector, strict=True):
            bisect.insort(values, float(value))

    def median(self) -> np.ndarray | None:
        """``[3]`` the per-component median (numpy's, the mean of the middle two for an even count); None before any."""
        count = len(self.sorted[0])
        if count == 0:
            return None
        middle = count // 2
        if count % 2:
            return np.array([values[middle] for values in self.sorted])
        return np.array([(values[middle - 1] + values[middle]) / 2 for values in self.sorted])
