"""Metric scale for predict's ``--camera-height``: every step measured on the road.

Each streamed pose is made metric as it comes (:class:`ltmvo.road_scale.RoadScale`): the road's
homography between the two frames, with the pose's rotation and direction and the camera's known
height, gives the step in metres. The search needs more pixels than the model's working size
(at 64x128 a KITTI road is a few dozen rows), so it reads the source's own frames, halved until
they are at most :data:`ROAD_MAX_HEIGHT` rows (KITTI's 376x1241: 188x620), K scaled to match.
The depth maps are scaled by the median ratio of the road's steps to the model's over the
sequence.
"""

from __future__ import annotations

import math

import numpy as np

from envs.sources import Resized, Source, origin_frames
from ltmvo.geometry.road_plane import RoadSearch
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
    """

    def __init__(self, source: Source, camera_height_m: float) -> None:
        origin, self.frames = origin_frames(source)
        size = road_size(origin.image_size)
        self.source = origin if size == origin.image_size else Resized(origin, *size)
        gap = int(np.diff(self.frames).max()) if len(self.frames) > 1 else 1
        self.scale = RoadScale(camera_height_m, RoadSearch(max_step_m=MAX_STEP_PER_FRAME_M * gap))

    @property
    def metres_per_unit(self) -> float:
        """Metres per unit of the model's depth: the median ratio of the road's steps to the model's."""
        return self.scale.metres_per_unit

    def reset(self, index: int) -> None:
        """Start at frame ``index`` of the streamed source."""
        self.scale.reset(self._image(index))

    def step(self, index: int, pose: np.ndarray) -> np.ndarray:
        """The metric float32 ``[6]`` T_{t-1->t} for frame ``index``, from the model's ``pose``."""
        return self.scale.step(self._image(index), self.source.K, pose)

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
        return (
            f"{name}: --camera-height {self.scale.camera_height_m:g} m: each step measured on the road "
            f"({height}x{width} frames; {pairs - kept} of {pairs} steps found, the others the model's times "
            f"the running median ratio); {depth}"
        )

    def _image(self, index: int) -> np.ndarray:
        return self.source.image(int(self.frames[index]))
