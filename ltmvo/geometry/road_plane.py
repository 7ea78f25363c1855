"""Step lengths in metres from the road plane's homography, for a camera at a known height.

A camera moving over a flat road sees the road's pixels move by the homography that the plane
induces. For the motion T_{a->b} = [R | t] (X_b = R X_a + t) and the road n . X_a = h in camera a
(n the unit normal towards the road, h the camera's height above it), a road pixel p_a lands at

    p_b ~ K (R + t n^T / h) K^-1 p_a.

Given R and the direction d = t / |t| from a monocular estimate, and h in metres, the step |t| in
metres is the one unknown: a 1-D photometric search over a road window of the two images finds it.
A small correction of the estimate's pitch is searched beside it, because a pitch error moves road
pixels as a step does. Monocular VO has taken its scale from the road so since Kitt et al., IV 2011
("Monocular Visual Odometry using a Planar Road Model to Solve Scale Ambiguity"); Song and
Chandraker, CVPR 2014, combine such cues.

The estimate's heading is searched as well (its direction turned about the road's normal, the
step's length kept as the answer): a direction a few degrees off moves road pixels sideways, which
a shorter step explains best, so the length would follow the direction's error.

The search runs coarse to fine: a grid over the headings and steps on every second pixel of the
window; then, at the best heading and at the estimate's own, a grid over the steps and pitches, a
finer grid around its best candidate and a parabola through the three best steps; the lower of
the two costs gives the answer.
The images are high-passed first (each less its box mean), so that exposure and vignetting do not
enter the residuals, and the residuals are trimmed (the largest are kerbs, cars and shadows that
move with the car).

Camera convention: x right, y down, z forward (KITTI's); T_{a->b} maps points of camera a to
camera b, as everywhere in the project. kornia warps by a homography but does not build the
plane-induced one from a pose and a plane, and has no search over it: both are written here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from kornia.filters import box_blur

from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry.camera import sample
from ltmvo.geometry.ground_plane import GroundRegion

__all__ = ["RoadSearch", "RoadStep", "plane_homography", "road_step"]


def plane_homography(
    K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, normal: torch.Tensor, height: torch.Tensor | float
) -> torch.Tensor:
    """The homography that the plane n . X_a = h induces between cameras a and b.

    Args:
        K: ``[3, 3]`` or ``[B, 3, 3]`` intrinsics (pixels), shared by both images.
        R: ``[B, 3, 3]`` rotation of T_{a->b}.
        t: ``[B, 3]`` translation of T_{a->b}, in the unit of ``height``.
        normal: ``[3]`` or ``[B, 3]`` the plane's unit normal in camera a, towards the plane.
        height: the plane's distance from camera a, scalar or ``[B]``.

    Returns:
        ``[B, 3, 3]`` H with p_b ~ H p_a for the pixels of the plane's points.

    Example:
        >>> K = torch.tensor([[100.0, 0, 64], [0, 100.0, 32], [0, 0, 1]])
        >>> H = plane_homography(K, torch.eye(3)[None], torch.zeros(1, 3), torch.tensor([0.0, 1, 0]), 1.65)
        >>> torch.allclose(H[0], torch.eye(3))
        True
    """
    check_shape(R, ["B", 3, 3], "R")
    check_shape(t, [R.shape[0], 3], "t")
    K = K.expand(R.shape[0], 3, 3) if K.dim() == 2 else K
    normal = normal.expand(R.shape[0], 3) if normal.dim() == 1 else normal
    height = torch.as_tensor(height, dtype=R.dtype, device=R.device).expand(R.shape[0])
    plane = R + t[:, :, None] * normal[:, None, :] / height[:, None, None]
    return K @ plane @ torch.linalg.inv(K)


@dataclass(frozen=True)
class RoadSearch:
    """The search of :func:`road_step`.

    Attributes:
        max_step_m: the longest step searched, metres (0 is the shortest).
        step_spacing_m: the coarse grid's spacing of steps; the fine grid's is a fifth of it.
        max_pitch_rad: the largest correction of the estimate's pitch searched, radians, both ways
            (5 values on the coarse grid, 7 at a third of its spacing on the fine one).
        max_heading_rad: the largest turn of the estimate's direction about the road's normal
            searched, radians, both ways (9 values; 0 takes the direction as it is).
        region: the image window taken for the road.
        blur: side of the box filter whose output is subtracted from each image.
        trim: share of the window's smallest residuals averaged.
    """

    max_step_m: float = 4.0
    step_spacing_m: float = 0.1
    max_pitch_rad: float = 0.006
    max_heading_rad: float = 0.07
    region: GroundRegion = GroundRegion(top=0.62, left=0.2, right=0.8)
    blur: int = 7
    trim: float = 0.7

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_step_m) and self.max_step_m > 0):
            raise ValueError(f"max_step_m: expected a positive number of metres, got {self.max_step_m!r}")
        if not (math.isfinite(self.step_spacing_m) and 0 < self.step_spacing_m <= self.max_step_m / 4):
            raise ValueError(f"step_spacing_m: expected a spacing in (0, max_step_m / 4], got {self.step_spacing_m!r}")
        if not (math.isfinite(self.max_pitch_rad) and self.max_pitch_rad >= 0):
            raise ValueError(f"max_pitch_rad: expected a non-negative angle, got {self.max_pitch_rad!r}")
        if not (math.isfinite(self.max_heading_rad) and 0 <= self.max_heading_rad < math.pi / 2):
            raise ValueError(f"max_heading_rad: expected an angle in [0, pi / 2), got {self.max_heading_rad!r}")
        if isinstance(self.blur, bool) or not isinstance(self.blur, int) or self.blur < 3 or self.blur % 2 == 0:
            raise ValueError(f"blur: expected an odd box side >= 3, got {self.blur!r}")
        if not 0.0 < self.trim <= 1.0:
            raise ValueError(f"trim: expected a share in (0, 1], got {self.trim!r}")


@dataclass(frozen=True)
class RoadStep:
    """One frame pair's step on the road.

    Attributes:
        step_m: |t| in metres; NaN where the search found no minimum inside its range.
        pitch_rad: the pitch correction at the minimum.
        cost: the trimmed mean residual there (of the high-passed images).
        heading_rad: the turn of the estimate's direction about the road's normal there.
    """

    step_m: float
    pitch_rad: float
    cost: float
    heading_rad: float = 0.0


def road_step(
    image_a: torch.Tensor,
    image_b: torch.Tensor,
    K: torch.Tensor,
    R: torch.Tensor,
    direction: torch.Tensor,
    camera_height_m: float,
    *,
    normal: torch.Tensor | None = None,
    search: RoadSearch = RoadSearch(),
) -> RoadStep:
    """The step length in metres between two frames of a road camera, from the road's homography.

    Args:
        image_a: ``[H, W]`` grey frame a (any range: it is high-passed).
        image_b: ``[H, W]`` grey frame b.
        K: ``[3, 3]`` intrinsics of these frames (pixels).
        R: ``[3, 3]`` the estimate's rotation of T_{a->b}.
        direction: ``[3]`` the estimate's translation of T_{a->b}; only its direction is used.
        camera_height_m: the camera's height above the road, metres.
        normal: ``[3]`` the road's unit normal in camera a, towards the road; default +y (a level
            camera).
        search: the grids and the window.

    Returns:
        The :class:`RoadStep`; its ``step_m`` is NaN where the best step lies on the grid's ends
        (no texture on the road, or a step beyond ``search.max_step_m``) or ``direction`` is zero.

    Example:
        >>> K = torch.tensor([[200.0, 0, 159.5], [0, 200.0, 59.5], [0, 0, 1]])
        >>> road = torch.rand(120, 320)
        >>> road_step(road, road, K, torch.eye(3), torch.tensor([0.0, 0, 1]), 1.65).step_m
        nan
    """
    for name, image in (("image_a", image_a), ("image_b", image_b)):
        if image.dim() != 2:
            raise ShapeError(f"{name}: expected [H, W], got {list(image.shape)}")
    check_shape(image_b, list(image_a.shape), "image_b")
    check_shape(K, [3, 3], "K")
    check_shape(R, [3, 3], "R")
    check_shape(direction, [3], "direction")
    if not (math.isfinite(camera_height_m) and camera_height_m > 0):
        raise ValueError(f"camera_height_m: expected a positive number of metres, got {camera_height_m!r}")
    d = direction.float()
    if not torch.isfinite(d).all() or float(d.norm()) < 1e-12:
        return RoadStep(math.nan, 0.0, math.nan)
    window = _RoadWindow(image_a.float(), image_b.float(), K.float(), search)
    n = torch.tensor([0.0, 1.0, 0.0]) if normal is None else normal.float()
    d, R = d / d.norm(), R.float()
    coarse_steps = torch.arange(0.0, search.max_step_m + 0.5 * search.step_spacing_m, search.step_spacing_m)
    candidates = [(d, 0.0)]
    if search.max_heading_rad > 0:
        headings = torch.linspace(-search.max_heading_rad, search.max_heading_rad, 9)
        turned = _turned(d, n, headings)  # [9, 3]
        costs = torch.stack(
            [window.costs(R[None], coarse_steps, direction, n, camera_height_m, subsample=2)[0] for direction in turned]
        )
        best = int(costs.min(dim=1).values.argmin())
        if torch.isfinite(costs[best]).any() and float(headings[best]) != 0.0:
            candidates.append((turned[best], float(headings[best])))
    # the heading grid's coarse costs pick a turn at the window's resolution; the full search at it
    # must also beat the estimate's own direction, whose heading is kept where the road cannot tell
    found = [
        _step_at(window, R, direction, n, camera_height_m, search, coarse_steps, heading)
        for direction, heading in candidates
    ]
    return min(found, key=lambda step: (math.isnan(step.step_m), step.cost))


def _step_at(
    window: _RoadWindow,
    R: torch.Tensor,
    d: torch.Tensor,
    n: torch.Tensor,
    h: float,
    search: RoadSearch,
    coarse_steps: torch.Tensor,
    heading: float,
) -> RoadStep:
    """The grid over ``coarse_steps`` and the pitches, the fine one and the parabola, for one unit direction ``d``."""
    spacing, pitch_spacing = search.step_spacing_m, search.max_pitch_rad / 2
    coarse_pitches = torch.linspace(-search.max_pitch_rad, search.max_pitch_rad, 5)
    costs = window.costs(_rot_x(coarse_pitches) @ R, coarse_steps, d, n, h, subsample=2)
    row, column = divmod(int(costs.argmin()), len(coarse_steps))
    if not 0 < column < len(coarse_steps) - 1 or not torch.isfinite(costs[row, column]):
        return RoadStep(math.nan, float(coarse_pitches[row]), float(costs[row, column]), heading)
    fine_spacing = spacing / 5
    fine_steps = coarse_steps[column] + fine_spacing * torch.arange(-5, 6)
    fine_pitches = coarse_pitches[row] + pitch_spacing / 3 * torch.arange(-3, 4)
    costs = window.costs(_rot_x(fine_pitches) @ R, fine_steps, d, n, h, subsample=1)
    row, column = divmod(int(costs.argmin()), len(fine_steps))
    step, centre = float(fine_steps[column]), float(costs[row, column])
    if 0 < column < len(fine_steps) - 1:
        left, right = float(costs[row, column - 1]), float(costs[row, column + 1])
        curvature = left - 2 * centre + right
        if curvature > 0:
            step += 0.5 * (left - right) / curvature * fine_spacing
    return RoadStep(step, float(fine_pitches[row]), centre, heading)


class _RoadWindow:
    """The high-passed images and the road window's pixels of one frame pair."""

    def __init__(self, image_a: torch.Tensor, image_b: torch.Tensor, K: torch.Tensor, search: RoadSearch) -> None:
        height, width = image_a.shape
        self.a, self.b = (_highpass(image, search.blur) for image in (image_a, image_b))
        self.K, self.trim, self.size = K, search.trim, (height, width)
        top = int(math.floor(search.region.top * height))
        left, right = int(math.floor(search.region.left * width)), int(math.ceil(search.region.right * width))
        self.rows, self.columns = torch.arange(top, height), torch.arange(left, right)

    def costs(
        self, rotations: torch.Tensor, steps: torch.Tensor, d: torch.Tensor, n: torch.Tensor, h: float, subsample: int
    ) -> torch.Tensor:
        """``[P, S]`` trimmed mean residuals for ``rotations`` ``[P, 3, 3]`` by ``steps`` ``[S]``."""
        height, width = self.size
        v, u = torch.meshgrid(self.rows[::subsample], self.columns[::subsample], indexing="ij")
        v, u = v.reshape(-1), u.reshape(-1)
        pixels = torch.stack([u.float(), v.float(), torch.ones(u.numel())])  # [3, N]
        values = self.a[0, 0, v, u]
        P, S = rotations.shape[0], steps.shape[0]
        H = plane_homography(self.K, rotations.repeat_interleave(S, 0), steps.repeat(P)[:, None] * d, n, h)
        mapped = H @ pixels  # [P*S, 3, N]
        uv = (mapped[:, :2] / mapped[:, 2:].clamp(min=1e-6)).transpose(1, 2)
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1)
        inside &= mapped[:, 2] > 1e-6
        warped = sample(self.b.expand(P * S, 1, height, width), uv[:, None]).reshape(P * S, -1)
        residuals = torch.where(inside, (warped - values).abs(), torch.inf)
        kept = int(self.trim * int(inside.sum(dim=1).min()))
        if kept < 1:
            return torch.full((P, S), torch.inf)
        return residuals.topk(kept, dim=1, largest=False, sorted=False).values.mean(dim=1).reshape(P, S)


def _turned(d: torch.Tensor, n: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """``[P, 3]``: the unit direction ``d`` turned about the unit axis ``n`` by each of ``angles`` ``[P]``."""
    c, s = torch.cos(angles)[:, None], torch.sin(angles)[:, None]
    return d * c + torch.linalg.cross(n, d) * s + n * torch.dot(n, d) * (1 - c)


def _rot_x(angles: torch.Tensor) -> torch.Tensor:
    """``[P]`` angles -> ``[P, 3, 3]`` rotations about the camera's x axis (a pitch)."""
    c, s = torch.cos(angles), torch.sin(angles)
    one, zero = torch.ones_like(angles), torch.zeros_like(angles)
    return torch.stack([one, zero, zero, zero, c, -s, zero, s, c], dim=-1).reshape(-1, 3, 3)


def _highpass(image: torch.Tensor, size: int) -> torch.Tensor:
    """``[H, W]`` image less its ``size`` x ``size`` box mean, as ``[1, 1, H, W]``."""
    image = image[None, None]
    return image - box_blur(image, (size, size), border_type="reflect")
