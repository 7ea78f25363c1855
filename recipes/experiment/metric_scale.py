"""Metric scale for predict's ``--camera-height``: the ground plane in the model's own depth.

The depth net and the pose net learn one scale together (the photometric warps tie them), so the
camera's height above the road in the predicted depth is its height in the trajectory's unit too.
For a camera mounted ``H`` metres above the road, ``H / h`` takes both to metres
(:func:`ltmvo.geometry.ground_plane.metric_scale`, the median over evenly spaced frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from envs.sources import Source
from ltmvo.geometry.ground_plane import camera_height, metric_scale
from ltmvo.nn.depth_net import disp_to_depth
from recipes.experiment.predict import frame_disparity

__all__ = ["GROUND_FRAMES", "MetricScale", "ground_scale"]

#: Frames whose ground plane is fitted (evenly spaced over the source).
GROUND_FRAMES = 64


@dataclass(frozen=True)
class MetricScale:
    """Metres per unit of the model's trajectory and depth.

    Attributes:
        scale: the factor (NaN where no frame showed a ground plane).
        camera_height_m: the given mounting height.
        heights: the camera's height above the road per fitted frame, in the model's unit (NaN
            where none was found).
    """

    scale: float
    camera_height_m: float
    heights: tuple[float, ...]

    @property
    def found(self) -> int:
        """Frames in which a ground plane was found."""
        return sum(1 for h in self.heights if math.isfinite(h))

    def describe(self, name: str) -> str:
        """One line of predict's summary."""
        if not math.isfinite(self.scale):
            return (
                f"{name}: --camera-height: no ground plane in any of {len(self.heights)} frames; "
                "the trajectory keeps the model's arbitrary scale"
            )
        return (
            f"{name}: --camera-height {self.camera_height_m:g} m: the road {self.camera_height_m / self.scale:.3f} "
            f"model units below the camera (median of {self.found} of {len(self.heights)} frames): "
            f"trajectory and depth x {self.scale:.3f}"
        )


def ground_scale(
    model: torch.nn.Module,
    source: Source,
    camera_height_m: float,
    depth_range: tuple[float, float],
    device: torch.device,
    frames: int = GROUND_FRAMES,
) -> MetricScale:
    """The metric scale of ``model``'s output on ``source`` from the camera's known height.

    Args:
        model: a :class:`~ltmvo.nn.vo_model.VOModel` (its ``depth`` net is used).
        source: the frames at the model's working size, with their ``K`` (pixels of those frames).
        camera_height_m: the camera's height above the road, metres (KITTI: 1.65).
        depth_range: the ``(min_depth, max_depth)`` the model's disparities map to.
        device: where the depth net runs.
        frames: how many evenly spaced frames to fit.
    """
    K = torch.as_tensor(source.K, dtype=torch.float64)
    indices = np.unique(np.linspace(0, len(source) - 1, min(frames, len(source))).round().astype(int))
    heights = []
    for index in indices:
        _, depth = disp_to_depth(frame_disparity(model, source.image(int(index)), device), *depth_range)
        heights.append(camera_height(depth.cpu(), K))
    return MetricScale(metric_scale(heights, camera_height_m), camera_height_m, tuple(heights))
