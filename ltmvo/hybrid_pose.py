"""A hybrid pose: the essential matrix of learned optical flow, scaled by the learned depth.

DF-VO (Zhan et al., ICRA 2020, "Visual Odometry Revisited: What Should Be Learnt?") keeps the
learning where it is strong, dense correspondences and depth, and leaves the motion to
multiple-view geometry. Per frame pair:

1. the optical flow I_{t-1} -> I_t of a FlowNet-S (PEnc with the pretraining's decoder,
   :class:`~ltmvo.nn.flownet_decoder.FlowNetS`) gives correspondences on a regular pixel grid;
2. the essential matrix with RANSAC and the cheirality check
   (:func:`~ltmvo.evaluation.geometric_baseline.pose_from_correspondences`) give R and the
   direction of t;
3. the inlier correspondences, triangulated with that unit-length motion, have depths z in camera
   t-1; the depth net's depth D_{t-1} at the same pixels over z, their median, is the length of
   t in the depth's unit (the learned pose's unit too: the two are trained together).

Where the geometry is degenerate (too little motion, too few inliers, no triangulated point in
front of the camera) the learned pose of the same frame is used, as DF-VO falls back to PnP.

Convention: T_{t-1->t} maps points of camera t-1 to camera t (X_t = R X_{t-1} + t), as
``cv2.recoverPose`` gives it and as the rest of the project uses it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ltmvo.agent import Observation, OnLearnedPose, StreamingVO
from ltmvo.errors import ShapeError
from ltmvo.evaluation.geometric_baseline import GeometricVOConfig, _normalise, pose_from_correspondences
from ltmvo.geometry import se3_numpy
from ltmvo.nn.depth_net import disp_to_depth
from ltmvo.nn.flownet_decoder import FlowNetS

__all__ = ["FlowPoseConfig", "HybridVO", "pose_from_flow"]


@dataclass(frozen=True)
class FlowPoseConfig:
    """Settings of :func:`pose_from_flow`.

    Attributes:
        grid_step: pixels between two sampled correspondences (in both directions).
        border: pixels left out at the image border (the flow is least reliable there).
        min_parallax_deg: triangulated points seen under a smaller angle are left out of the scale.
        min_scale_points: fewest triangulated points for a scale; fewer: ``"no_scale"``.
        geometry: the essential matrix's RANSAC and degeneracy thresholds.
    """

    grid_step: int = 2
    border: int = 2
    min_parallax_deg: float = 0.2
    min_scale_points: int = 20
    geometry: GeometricVOConfig = GeometricVOConfig(ransac_threshold_px=0.5, min_flow_px=0.3)


def pose_from_flow(
    flow: np.ndarray, depth: np.ndarray, K: np.ndarray, config: FlowPoseConfig = FlowPoseConfig()
) -> tuple[str, np.ndarray]:
    """T_{t-1->t} from the flow of frame t-1 to frame t and the depth of frame t-1.

    Args:
        flow: ``[H, W, 2]`` (u, v) in pixels: pixel p of frame t-1 moves to p + flow(p) in frame t.
        depth: ``[H, W]`` depth of frame t-1 (any unit: the translation comes out in it); values
            that are not finite and positive are ignored.
        K: ``[3, 3]`` intrinsics in pixels of both frames.
        config: grid, thresholds.

    Returns:
        ``(status, T)``: ``"ok"`` and the scaled float64 ``[4, 4]`` T_{t-1->t}; else the status of
        :func:`~ltmvo.evaluation.geometric_baseline.pose_from_correspondences` (``"no_motion"``,
        ``"too_few_features"``, ``"ransac_failed"``) or ``"no_scale"``, with the identity.

    Example:
        >>> K = np.array([[60.0, 0, 63.5], [0, 60.0, 31.5], [0, 0, 1]])
        >>> v, u = np.mgrid[0:64, 0:128].astype(float)
        >>> depth = 10.0 + 5.0 * np.sin(u / 9.0) * np.cos(v / 7.0)
        >>> X = np.stack([(u - 63.5) / 60, (v - 31.5) / 60, np.ones_like(u)], -1) * depth[..., None]
        >>> Xt = X + [0.1, 0.0, -0.8]  # X_t = R X_{t-1} + t with R = I: 0.8 forward, 0.1 to the left
        >>> flow = np.stack([60 * Xt[..., 0] / Xt[..., 2] + 63.5 - u, 60 * Xt[..., 1] / Xt[..., 2] + 31.5 - v], -1)
        >>> status, T = pose_from_flow(flow, depth, K)
        >>> status, (np.round(T[:3, 3], 3) + 0.0).tolist()
        ('ok', [0.1, 0.0, -0.8])
    """
    flow, depth = np.asarray(flow, dtype=np.float64), np.asarray(depth, dtype=np.float64)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ShapeError(f"flow: expected [H, W, 2], got {list(flow.shape)}")
    if depth.shape != flow.shape[:2]:
        raise ShapeError(f"depth: expected {list(flow.shape[:2])} (the flow's size), got {list(depth.shape)}")
    height, width = depth.shape
    b, s = config.border, config.grid_step
    v, u = np.mgrid[b : height - b : s, b : width - b : s]
    v, u = v.ravel(), u.ravel()
    prev = np.stack([u, v], axis=1).astype(np.float64)
    cur = prev + flow[v, u]
    inside = (cur[:, 0] >= 0) & (cur[:, 0] <= width - 1) & (cur[:, 1] >= 0) & (cur[:, 1] <= height - 1)
    prev, cur, v, u = prev[inside], cur[inside], v[inside], u[inside]
    status, pose = pose_from_correspondences(prev, cur, K, config=config.geometry)
    if status != "ok":
        return status, pose
    rot, direction = pose[:3, :3], pose[:3, 3]
    n_prev, n_cur = _normalise(prev, K), _normalise(cur, K)
    points = cv2.triangulatePoints(np.eye(3, 4), np.hstack([rot, direction[:, None]]), n_prev.T, n_cur.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (points[:3] / points[3]).T  # [M, 3] in camera t-1, for |t| = 1
    rays_prev = np.concatenate([n_prev, np.ones((len(n_prev), 1))], axis=1)
    rays_cur = np.concatenate([n_cur, np.ones((len(n_cur), 1))], axis=1) @ rot  # camera t's rays in camera t-1
    cosines = np.sum(rays_prev * rays_cur, axis=1) / (
        np.linalg.norm(rays_prev, axis=1) * np.linalg.norm(rays_cur, axis=1)
    )
    parallax = np.degrees(np.arccos(np.clip(cosines, -1.0, 1.0)))
    learned = depth[v, u]
    good = (
        np.isfinite(X).all(axis=1)
        & (X[:, 2] > 0)
        & np.isfinite(learned)
        & (learned > 0)
        & (parallax >= config.min_parallax_deg)
    )
    if good.sum() < config.min_scale_points:
        return "no_scale", np.eye(4)
    pose[:3, 3] = direction * float(np.median(learned[good] / X[good, 2]))
    return "ok", pose


class HybridVO(OnLearnedPose):
    """Streaming VO with the hybrid pose, in :class:`~ltmvo.agent.StreamingVO`'s interface.

    Args:
        learned: the trained model as a streaming agent: its depth net scales the geometry, and
            its pose stands in where the geometry is degenerate (it streams alongside, so its
            recurrent state is always current).
        flownet: a FlowNet-S at the model's working size (PEnc and its pretraining decoder).
        depth_range: the ``(min_depth, max_depth)`` the model's disparities map to.
        config: :func:`pose_from_flow`'s settings.

    Attributes:
        statuses: per frame after the first, the status of :func:`pose_from_flow` (``"ok"`` where
            the hybrid pose was used, else why the learned one was).
    """

    needs_intrinsics = "the hybrid pose"

    def __init__(
        self,
        learned: StreamingVO,
        flownet: FlowNetS,
        depth_range: tuple[float, float],
        config: FlowPoseConfig = FlowPoseConfig(),
    ) -> None:
        super().__init__(learned)
        self.flownet = flownet.to(learned.device).eval()
        self.depth_range = depth_range
        self.config = config
        self.statuses: list[str] = []
        self._previous: tuple[torch.Tensor, np.ndarray] | None = None

    def reset(self, observation: Observation) -> None:
        """Start a new stream at ``observation`` (a dict with ``"image"`` and ``"intrinsics"``)."""
        self.learned.reset(observation)
        self.statuses = []
        self._previous = self._frame_and_depth(observation)

    def act(self, observation: Observation) -> np.ndarray:
        """Advance by one frame: float32 ``[6]`` (rx, ry, rz, tx, ty, tz) of T^_{t-1->t}."""
        if self._previous is None:
            raise RuntimeError("act: the stream has not started; call reset(first observation) first")
        learned = self.learned.act(observation)
        frame, depth = self._frame_and_depth(observation)
        previous, previous_depth = self._previous
        with torch.inference_mode():
            flow = self.flownet.flow(previous, frame)[0].permute(1, 2, 0).cpu().numpy()
        status, pose = pose_from_flow(flow, previous_depth, self._intrinsics(observation), self.config)
        self.statuses.append(status)
        self._previous = (frame, depth)
        return se3_numpy.to_vec(pose).astype(np.float32) if status == "ok" else learned

    def _frame_and_depth(self, observation: Observation) -> tuple[torch.Tensor, np.ndarray]:
        frame = self.learned._frame(observation, "observation")
        with torch.inference_mode():
            disps, _ = self.model.depth(frame[None])
            _, depth = disp_to_depth(disps[0][0, 0, 0].float(), *self.depth_range)
        return frame, depth.cpu().numpy()
