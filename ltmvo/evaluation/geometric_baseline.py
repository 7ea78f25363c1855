"""A geometric baseline: frame-to-frame monocular VO with OpenCV.

Per frame pair: Shi-Tomasi corners of the previous frame tracked into the current one with
pyramidal Lucas-Kanade (kept if the backward track returns within ``max_forward_backward_px``), the
essential matrix with RANSAC (``cv2.findEssentialMat``) and the cheirality check of
``cv2.recoverPose``. It gives the results tables the geometric row the paper's tables have; it has
no keyframes, no mapping and no bundle adjustment.

Convention: ``recoverPose(E, pts_{t-1}, pts_t)`` returns R, t with X_t = R X_{t-1} + t for scene
points X expressed in camera t-1 and camera t, i.e. exactly the project's T_{t-1->t}. Camera-to-world
poses follow with :func:`ltmvo.evaluation.trajectory.chain` (P_t = P_{t-1} T_{t-1->t}^{-1}).

Monocular scale is unobservable: every translation has unit norm (or is zero, see below); align the
chained trajectory with Sim(3) before comparing it to metric ground truth.

Degenerate frames (reported in :attr:`GeometricVO.statuses`):

- ``"no_motion"``: the median feature displacement is below ``min_flow_px``; the camera is taken to
  stand still: identity rotation, zero translation.
- ``"too_few_features"`` / ``"ransac_failed"``: too few tracked features, or no essential matrix
  with enough inliers in front of both cameras; constant-motion guess: identity rotation and the
  previous frame's unit translation direction (zero if there is none yet).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from ltmvo.errors import DataError, ShapeError

__all__ = ["GeometricVO", "GeometricVOConfig", "geometric_vo", "pose_from_correspondences"]


@dataclass(frozen=True)
class GeometricVOConfig:
    """Settings of :class:`GeometricVO`.

    Attributes:
        max_features: corners detected per frame.
        gftt_quality: ``qualityLevel`` of ``cv2.goodFeaturesToTrack``.
        gftt_min_distance: minimum corner spacing in pixels.
        lk_window: Lucas-Kanade window size in pixels.
        lk_levels: pyramid levels above the image for Lucas-Kanade.
        max_forward_backward_px: largest accepted forward-backward tracking error in pixels.
        ransac_threshold_px: RANSAC inlier threshold (distance to the epipolar line) in pixels.
        ransac_confidence: RANSAC confidence.
        min_matches: fewest correspondences to attempt an essential matrix.
        min_inliers: fewest RANSAC inliers that pass the cheirality check for a valid pose.
        min_flow_px: below this median displacement the frame counts as "no motion".
    """

    max_features: int = 1000
    gftt_quality: float = 0.01
    gftt_min_distance: int = 7
    lk_window: int = 21
    lk_levels: int = 3
    max_forward_backward_px: float = 1.0
    ransac_threshold_px: float = 1.0
    ransac_confidence: float = 0.999
    min_matches: int = 30
    min_inliers: int = 15
    min_flow_px: float = 0.5


def _to_gray(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise DataError(f"image: expected uint8 pixels, got {arr.dtype}")
    if arr.ndim == 2:
        return arr
    if arr.ndim == 3 and arr.shape[2] == 3:
        return cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY)
    if arr.ndim == 3 and arr.shape[2] == 1:
        return arr[:, :, 0]
    raise ShapeError(f"image: expected shape [H, W, 3] or [H, W], got {list(arr.shape)}")


def _check_intrinsics(K: np.ndarray) -> np.ndarray:
    arr = np.asarray(K, dtype=np.float64)
    if arr.shape != (3, 3):
        raise ShapeError(f"K: expected shape [3, 3], got {list(arr.shape)}")
    if not np.isfinite(arr).all() or arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise DataError(f"K: expected finite intrinsics with positive focal lengths, got {arr.tolist()}")
    return arr


def _normalise(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``[M, 2]`` -> normalised image coordinates K^-1 [u v 1]^T, ``[M, 2]``."""
    hom = np.concatenate([points, np.ones((points.shape[0], 1))], axis=1) @ np.linalg.inv(K).T
    return hom[:, :2] / hom[:, 2:3]


def pose_from_correspondences(
    pts_prev: np.ndarray,
    pts_cur: np.ndarray,
    K_prev: np.ndarray,
    K_cur: np.ndarray | None = None,
    config: GeometricVOConfig | None = None,
) -> tuple[str, np.ndarray]:
    """Relative pose of two views from pixel correspondences (essential matrix + cheirality).

    Args:
        pts_prev: pixel positions (u, v) in the previous image, ``[M, 2]``.
        pts_cur: the matching positions in the current image, ``[M, 2]``.
        K_prev: intrinsics ``[3, 3]`` of the previous image.
        K_cur: intrinsics ``[3, 3]`` of the current image (default: ``K_prev``).
        config: thresholds (``min_matches``, ``min_flow_px``, RANSAC settings, ``min_inliers``).

    Returns:
        ``(status, T)``: status ``"ok"``, ``"no_motion"``, ``"too_few_features"`` or
        ``"ransac_failed"``, and T_{prev->cur} float64 ``[4, 4]`` with X_cur = R X_prev + t and |t| = 1
        for ``"ok"``; the identity otherwise.
    """
    cfg = config or GeometricVOConfig()
    prev = np.asarray(pts_prev, dtype=np.float64)
    cur = np.asarray(pts_cur, dtype=np.float64)
    if prev.ndim != 2 or prev.shape[1] != 2 or cur.shape != prev.shape:
        raise ShapeError(f"pts_prev, pts_cur: expected two [M, 2] arrays, got {list(prev.shape)} and {list(cur.shape)}")
    K_prev = _check_intrinsics(K_prev)
    K_cur = K_prev if K_cur is None else _check_intrinsics(K_cur)
    pose = np.eye(4)
    if prev.shape[0] < cfg.min_matches:
        return "too_few_features", pose
    if np.median(np.linalg.norm(cur - prev, axis=1)) < cfg.min_flow_px:
        return "no_motion", pose
    # Normalised coordinates let the two frames have different intrinsics.
    norm_prev, norm_cur = _normalise(prev, K_prev), _normalise(cur, K_cur)
    focal = 0.25 * (K_prev[0, 0] + K_prev[1, 1] + K_cur[0, 0] + K_cur[1, 1])
    essential, mask = cv2.findEssentialMat(
        norm_prev,
        norm_cur,
        np.eye(3),
        method=cv2.RANSAC,
        prob=cfg.ransac_confidence,
        threshold=cfg.ransac_threshold_px / focal,
    )
    if essential is None or mask is None or essential.shape[0] % 3 or essential.shape[1:] != (3,):
        return "ransac_failed", pose
    best = (0, np.eye(3), np.zeros(3))
    # The five-point solver may return several candidates stacked as [3k, 3]; keep the one with
    # most points in front of both cameras.
    for candidate in essential.reshape(-1, 3, 3):
        inliers, rot, trans, _ = cv2.recoverPose(candidate, norm_prev, norm_cur, np.eye(3), mask=mask.copy())
        if inliers > best[0]:
            best = (int(inliers), rot, trans.ravel())
    inliers, rot, trans = best
    if inliers < cfg.min_inliers:
        return "ransac_failed", pose
    # recoverPose's (R, t) maps points of the first camera to the second: T_{prev->cur} as is.
    pose[:3, :3] = rot
    pose[:3, 3] = trans / np.linalg.norm(trans)
    return "ok", pose


class GeometricVO:
    """Streaming frame-to-frame monocular VO; feed frames with :meth:`step`.

    Args:
        config: feature and RANSAC settings.

    Example::

        vo = GeometricVO()
        T_rel = vo.run(frames)  # frames: iterable of (image [H, W(, 3)] uint8, K [3, 3])
        P = chain(T_rel)        # [N, 4, 4] camera-to-world, unit-norm steps
    """

    def __init__(self, config: GeometricVOConfig | None = None) -> None:
        self.config = config or GeometricVOConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame and the motion history."""
        self._prev_gray: np.ndarray | None = None
        self._prev_K: np.ndarray | None = None
        self._prev_direction = np.zeros(3)
        #: One status per estimated motion: "ok", "no_motion", "too_few_features" or "ransac_failed".
        self.statuses: list[str] = []

    def step(self, image: np.ndarray, K: np.ndarray) -> np.ndarray | None:
        """Take the next frame.

        Args:
            image: ``[H, W, 3]`` RGB or ``[H, W]`` grey, uint8.
            K: intrinsics ``[3, 3]`` of this image, in pixels.

        Returns:
            T_{t-1->t} float64 ``[4, 4]`` (unit-norm or zero translation), or ``None`` for the first
            frame after :meth:`reset`.
        """
        gray = _to_gray(image)
        intrinsics = _check_intrinsics(K)
        prev_gray, prev_K = self._prev_gray, self._prev_K
        self._prev_gray, self._prev_K = gray, intrinsics
        if prev_gray is None or prev_K is None:
            return None
        if prev_gray.shape != gray.shape:
            raise ShapeError(f"image: size changed from {list(prev_gray.shape)} to {list(gray.shape)} mid-sequence")
        pts_prev, pts_cur = self._correspondences(prev_gray, gray)
        status, pose = pose_from_correspondences(pts_prev, pts_cur, prev_K, intrinsics, self.config)
        self.statuses.append(status)
        if status == "ok":
            self._prev_direction = pose[:3, 3].copy()
        elif status != "no_motion":
            pose[:3, 3] = self._prev_direction  # constant-motion guess, rotation left at identity
        return pose

    def run(self, frames: Iterable[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """Motions of a whole sequence (resets first).

        Args:
            frames: ``(image, K)`` pairs, images ``[H, W, 3]`` or ``[H, W]`` uint8, K ``[3, 3]``.

        Returns:
            T_{t-1->t} for t = 1..N-1, float64 ``[N-1, 4, 4]``.
        """
        self.reset()
        motions = [pose for image, K in frames if (pose := self.step(image, K)) is not None]
        if not motions:
            raise DataError("frames: need at least two frames")
        return np.stack(motions)

    def _correspondences(self, prev: np.ndarray, cur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Matched pixel positions ``[M, 2]`` in the previous and the current image."""
        cfg = self.config
        corners = cv2.goodFeaturesToTrack(prev, cfg.max_features, cfg.gftt_quality, cfg.gftt_min_distance)
        if corners is None:
            return np.zeros((0, 2)), np.zeros((0, 2))
        corners = corners.astype(np.float32)
        lk = dict(winSize=(cfg.lk_window, cfg.lk_window), maxLevel=cfg.lk_levels)
        tracked, ok_fwd, _ = cv2.calcOpticalFlowPyrLK(prev, cur, corners, None, **lk)
        back, ok_bwd, _ = cv2.calcOpticalFlowPyrLK(cur, prev, tracked, None, **lk)
        fb_error = np.linalg.norm((back - corners).reshape(-1, 2), axis=1)
        keep = (ok_fwd.ravel() == 1) & (ok_bwd.ravel() == 1) & (fb_error < cfg.max_forward_backward_px)
        return corners.reshape(-1, 2)[keep].astype(np.float64), tracked.reshape(-1, 2)[keep].astype(np.float64)


def geometric_vo(
    frames: Iterable[tuple[np.ndarray, np.ndarray]], config: GeometricVOConfig | None = None
) -> np.ndarray:
    """Frame-to-frame motions of a sequence with :class:`GeometricVO`.

    Args:
        frames: ``(image, K)`` pairs, images ``[H, W, 3]`` RGB or ``[H, W]`` grey uint8, K ``[3, 3]``.
        config: feature and RANSAC settings.

    Returns:
        T_{t-1->t} float64 ``[N-1, 4, 4]``, translations of unit norm (zero for "no motion" frames).
    """
    return GeometricVO(config).run(frames)
