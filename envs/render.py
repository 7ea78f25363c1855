"""Top-down trajectory panel for ``VOSequenceEnv.render()``: drawn with OpenCV, no matplotlib."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["side_by_side", "topdown_panel"]

_ESTIMATE = (230, 80, 40)  # RGB
_TRUTH = (40, 170, 60)
_BACKGROUND = 245


def topdown_panel(estimated: np.ndarray, truth: np.ndarray | None, size: int) -> np.ndarray:
    """A ``size`` x ``size`` RGB uint8 view from above (x right, z up the panel) of camera paths.

    Both paths start at the origin (positions relative to the episode's first camera). With a
    ground truth, the estimate is scaled by the least-squares factor onto it (monocular estimates
    have no metric scale); the two are drawn in one frame with equal axes.

    Args:
        estimated: ``[N, 3]`` estimated camera positions.
        truth: ``[N, 3]`` true positions, or ``None``.
        size: panel side in pixels.

    Returns:
        ``[size, size, 3]`` uint8.
    """
    panel = np.full((size, size, 3), _BACKGROUND, dtype=np.uint8)
    est = np.asarray(estimated, dtype=np.float64)[:, [0, 2]]
    paths = []
    if truth is not None:
        gt = np.asarray(truth, dtype=np.float64)[:, [0, 2]]
        norm = float(np.sum(est * est))
        scale = float(np.sum(est * gt)) / norm if norm > 1e-12 else 1.0
        est = est * (scale if scale > 0 else 1.0)
        paths.append((gt, _TRUTH))
    paths.append((est, _ESTIMATE))
    points = np.concatenate([p for p, _ in paths], axis=0)
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = max(float(np.max(hi - lo)), 1.0)
    margin = 0.08 * size
    scale_px = (size - 2 * margin) / span
    centre = 0.5 * (lo + hi)
    for path, colour in paths:
        px = (path[:, 0] - centre[0]) * scale_px + size / 2
        py = size / 2 - (path[:, 1] - centre[1]) * scale_px
        pts = np.stack([px, py], -1).round().astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(panel, [pts], isClosed=False, color=colour, thickness=1, lineType=cv2.LINE_AA)
        cv2.circle(panel, tuple(int(v) for v in pts[-1, 0]), 2, colour, -1, lineType=cv2.LINE_AA)
    return panel


def side_by_side(image: np.ndarray, panel: np.ndarray) -> np.ndarray:
    """``image`` and ``panel`` next to each other, the shorter padded at the bottom: uint8 RGB."""
    height = max(image.shape[0], panel.shape[0])
    out = np.full((height, image.shape[1] + panel.shape[1], 3), _BACKGROUND, dtype=np.uint8)
    out[: image.shape[0], : image.shape[1]] = image
    out[: panel.shape[0], image.shape[1] :] = panel
    return out
