"""The ground plane in a depth map, and the metric scale that a known camera height gives.

Monocular VO recovers motion and depth up to one scale. A camera mounted at a known height H above
a flat road fixes it: fit the road plane to the depth map's back-projected points, read the
camera's height h above it in the depth's unit, and scale by s = H / h. DNet (Xue et al., IROS 2020,
"Toward Hierarchical Self-Supervised Monocular Absolute Depth Estimation for Autonomous Driving
Applications") recovers scale so, from the ground points of the predicted depth.

Camera convention: x right, y down, z forward (KITTI's). The road lies below the camera, so its
points have y > 0, and its plane is n . X = h with a unit normal n close to +y (pointing down, to
the road) and h > 0 the camera's height above it.

The fit is a RANSAC over plane hypotheses from point triples, in torch (kornia has no plane RANSAC
for point clouds): the hypotheses are restricted to normals within ``max_tilt_deg`` of +y (a
camera mounted roughly level), the inlier threshold is relative to each hypothesis' height (so the
fit does not depend on the depth's unknown scale), and the winner is refined by least squares
(the smallest singular vector of its centred inliers).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry.camera import backproject

__all__ = ["GroundFit", "GroundRegion", "camera_height", "fit_ground_plane", "metric_scale"]


@dataclass(frozen=True)
class GroundRegion:
    """Where the road is looked for: a window of the image, as fractions of its height and width.

    The default is the lower part of the image around its centre, where a forward-looking car
    camera sees the road (below the horizon, between the kerbs).

    Attributes:
        top: first row of the window, as a fraction of the height (0 the top row, 1 the bottom).
        left: first column, as a fraction of the width.
        right: end column (exclusive), as a fraction of the width.
    """

    top: float = 0.6
    left: float = 0.25
    right: float = 0.75

    def __post_init__(self) -> None:
        if not (0.0 <= self.top < 1.0 and 0.0 <= self.left < self.right <= 1.0):
            raise ValueError(
                f"ground region: expected 0 <= top < 1 and 0 <= left < right <= 1, got "
                f"top={self.top}, left={self.left}, right={self.right}"
            )


@dataclass(frozen=True)
class GroundFit:
    """One image's ground plane n . X = h (camera frame, y down).

    Attributes:
        height: h, the camera's height above the plane in the depth's unit; NaN where no plane
            was found (too few points in the region, or none of the hypotheses level enough).
        normal: ``[3]`` the plane's unit normal, towards the road (y > 0).
        inlier_fraction: share of the region's points within the threshold of the plane.
    """

    height: float
    normal: torch.Tensor
    inlier_fraction: float


def _region_points(depth: torch.Tensor, K: torch.Tensor, region: GroundRegion) -> torch.Tensor:
    """``[M, 3]`` camera-frame points of the region's pixels with a finite positive depth."""
    height, width = depth.shape[-2:]
    points = backproject(depth.reshape(1, 1, height, width), K.reshape(1, 3, 3))[0]
    top = int(math.floor(region.top * height))
    left, right = int(math.floor(region.left * width)), int(math.ceil(region.right * width))
    window = points[:, top:, left:right].reshape(3, -1).T
    z = window[:, 2]
    return window[torch.isfinite(window).all(dim=1) & (z > 0)]


def fit_ground_plane(
    depth: torch.Tensor,
    K: torch.Tensor,
    *,
    region: GroundRegion = GroundRegion(),
    max_tilt_deg: float = 15.0,
    threshold: float = 0.05,
    hypotheses: int = 256,
    max_points: int = 4096,
    seed: int = 0,
) -> GroundFit:
    """The road plane below the camera in one depth map.

    Args:
        depth: ``[H, W]`` (or ``[1, 1, H, W]``) camera-z depth, any unit; zero, negative or
            non-finite values are ignored (no depth there).
        K: ``[3, 3]`` intrinsics in pixels of ``depth``.
        region: the image window searched for the road.
        max_tilt_deg: the largest angle between a plane's normal and the camera's +y axis (its
            down direction) that is taken for the road.
        threshold: a point is an inlier of a plane of height h within ``threshold * h`` of it.
        hypotheses: RANSAC's plane hypotheses (point triples).
        max_points: the region's points are subsampled to at most this many (evenly spaced).
        seed: the draw of the triples (a fixed seed: the same depth gives the same plane).

    Returns:
        the :class:`GroundFit`; its height is NaN where no plane is found.

    Example:
        >>> K = torch.tensor([[50.0, 0.0, 31.5], [0.0, 50.0, 15.5], [0.0, 0.0, 1.0]])
        >>> v = torch.arange(32.0)[:, None].expand(32, 64)
        >>> depth = torch.where(v > 15.5, 50.0 * 1.65 / (v - 15.5).clamp(min=1e-6), torch.tensor(0.0))
        >>> round(fit_ground_plane(depth, K).height, 3)
        1.65
    """
    depth = depth.detach()
    if depth.dim() == 4:
        check_shape(depth, [1, 1, "H", "W"], "depth")
    elif depth.dim() != 2:
        raise ShapeError(f"depth: expected [H, W] or [1, 1, H, W], got {list(depth.shape)}")
    check_shape(K, [3, 3], "K")
    points = _region_points(depth.double(), K.detach().double().to(depth.device), region)
    nowhere = GroundFit(math.nan, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), 0.0)
    if points.shape[0] < 3:
        return nowhere
    if points.shape[0] > max_points:
        points = points[torch.linspace(0, points.shape[0] - 1, max_points, device=points.device).long()]
    generator = torch.Generator(device="cpu").manual_seed(seed)
    triples = torch.randint(points.shape[0], (hypotheses, 3), generator=generator).to(points.device)
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    normals = torch.linalg.cross(b - a, c - a)
    lengths = normals.norm(dim=1, keepdim=True)
    normals = normals / lengths.clamp(min=1e-12)
    normals = normals * torch.where(normals[:, 1:2] < 0, -1.0, 1.0)  # towards the road (+y)
    heights = (normals * a).sum(dim=1)
    level = (lengths[:, 0] > 1e-12) & (normals[:, 1] >= math.cos(math.radians(max_tilt_deg))) & (heights > 0)
    if not bool(level.any()):
        return nowhere
    residuals = (points @ normals.T - heights).abs()  # [M, hypotheses]
    inliers = residuals < threshold * heights.clamp(min=0)
    counts = torch.where(level, inliers.sum(dim=0), -1)
    best = int(counts.argmax())
    chosen = points[inliers[:, best]]
    if chosen.shape[0] < 3:
        return nowhere
    normal, height = _least_squares_plane(chosen, normals[best])
    if not (normal[1] >= math.cos(math.radians(max_tilt_deg)) and height > 0):
        normal, height = normals[best], float(heights[best])
    fraction = float((points @ normal - height).abs().lt(threshold * height).double().mean())
    return GroundFit(float(height), normal, fraction)


def _least_squares_plane(points: torch.Tensor, reference: torch.Tensor) -> tuple[torch.Tensor, float]:
    """The total-least-squares plane of ``[M, 3]`` points: (unit normal on ``reference``'s side, height)."""
    centre = points.mean(dim=0)
    normal = torch.linalg.svd(points - centre, full_matrices=False).Vh[-1]
    if float(normal @ reference) < 0:
        normal = -normal
    return normal, float(normal @ centre)


def camera_height(depth: torch.Tensor, K: torch.Tensor, **options: object) -> float:
    """The camera's height above the road in ``depth``'s unit (NaN where none is found).

    ``options`` are those of :func:`fit_ground_plane`. The metric scale of a depth map (and of the
    poses learned with it) is ``H / camera_height(depth, K)`` for a camera mounted H metres above
    the road (KITTI: 1.65 m).
    """
    return fit_ground_plane(depth, K, **options).height  # type: ignore[arg-type]


def metric_scale(heights: Sequence[float], camera_height_m: float) -> float:
    """The factor that takes a trajectory (and its depth) to metres: ``camera_height_m`` over the
    median of the per-frame camera heights (in the estimate's unit) where a ground plane was found.

    Args:
        heights: per-frame :func:`camera_height` values; NaN where no ground was found.
        camera_height_m: the camera's mounting height above the road, metres (KITTI: 1.65).

    Returns:
        the scale; NaN where no frame has a ground plane.
    """
    if not (math.isfinite(camera_height_m) and camera_height_m > 0):
        raise ValueError(f"camera_height_m: expected a positive number of metres, got {camera_height_m!r}")
    found = torch.tensor([h for h in heights if math.isfinite(h) and h > 0], dtype=torch.float64)
    if found.numel() == 0:
        return math.nan
    return camera_height_m / float(found.median())
