"""Trajectory and error plots (PNG), drawn off-screen with matplotlib's Agg canvas.

Figures are built with ``matplotlib.figure.Figure`` and never touch pyplot's global state, so
plotting works without a display and from any thread. Files are written atomically.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ltmvo.evaluation.metrics import KittiErrors
from ltmvo.evaluation.trajectory import check_poses
from ltmvo.files import atomic_write

Plane = Literal["xz", "xy", "yz"]
_AXES = {"x": 0, "y": 1, "z": 2}

__all__ = ["Plane", "plot_errors_per_length", "plot_trajectories", "trajectory_image"]


def _figure(size: tuple[int, int], dpi: int) -> Figure:
    width, height = size
    if width < 50 or height < 50 or dpi < 10:
        raise ValueError(f"size: expected at least 50x50 pixels at dpi >= 10, got {size} at dpi {dpi}")
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    """Render ``fig`` to PNG at exactly its pixel size and move it into place atomically."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=fig.dpi)
    return atomic_write(path, buffer.getvalue())


def plot_trajectories(
    path: str | os.PathLike,
    gt: Any,
    estimates: Mapping[str, Any],
    *,
    plane: Plane = "xz",
    title: str | None = None,
    size: tuple[int, int] = (800, 800),
    dpi: int = 100,
) -> Path:
    """Top-down view of the ground truth and several estimates (the paper's Fig. 5 style).

    Plots positions only, as given: align the estimates first (e.g. with
    :func:`ltmvo.evaluation.metrics.align_trajectory`). Axes have equal scale.

    Args:
        path: PNG file to write.
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``, or ``None`` for estimates only.
        estimates: method name -> poses ``[M, 4, 4]`` (lengths may differ from ``gt``).
        plane: the two world axes shown (horizontal, vertical). ``"xz"`` is top-down for KITTI,
            whose world frame is the first camera's (x right, y down, z forward); ``"xy"`` for
            TUM's motion-capture frame (z up).
        title: figure title.
        size: (width, height) of the image in pixels.
        dpi: rendering resolution (text size scales with it).

    Returns:
        The path written.
    """
    return _save(_trajectory_figure(gt, estimates, plane=plane, title=title, size=size, dpi=dpi), path)


def trajectory_image(gt: Any, estimates: Mapping[str, Any], *, title: str | None = None, **options: Any) -> np.ndarray:
    """:func:`plot_trajectories`' figure as a uint8 RGB array ``[height, width, 3]`` (a TensorBoard
    image); ``options``: its ``plane``, ``size`` (here 400 x 400 unless given) and ``dpi``."""
    options = {"plane": "xz", "size": (400, 400), "dpi": 100, **options}
    fig = _trajectory_figure(gt, estimates, title=title, **options)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def _trajectory_figure(
    gt: Any, estimates: Mapping[str, Any], *, plane: Plane, title: str | None, size: tuple[int, int], dpi: int
) -> Figure:
    if plane not in ("xz", "xy", "yz"):
        raise ValueError(f"plane: expected 'xz', 'xy' or 'yz', got {plane!r}")
    if gt is None and not estimates:
        raise ValueError("gt, estimates: nothing to plot")
    h_axis, v_axis = _AXES[plane[0]], _AXES[plane[1]]
    fig = _figure(size, dpi)
    ax = fig.add_subplot(1, 1, 1)
    if gt is not None:
        ref = check_poses(gt, "gt")[:, :3, 3]
        ax.plot(
            ref[:, h_axis], ref[:, v_axis], color="black", linestyle="--", linewidth=1.5, label="Ground truth", zorder=3
        )
        ax.plot(ref[0, h_axis], ref[0, v_axis], marker="o", color="black", linestyle="none", label="Start")
    for name, poses in estimates.items():
        pos = check_poses(poses, f"estimates[{name!r}]")[:, :3, 3]
        ax.plot(pos[:, h_axis], pos[:, v_axis], linewidth=1.2, label=name)
    ax.set_xlabel(f"{plane[0]} (m)")
    ax.set_ylabel(f"{plane[1]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_errors_per_length(
    path: str | os.PathLike,
    results: Mapping[str, KittiErrors],
    *,
    title: str | None = None,
    size: tuple[int, int] = (1000, 420),
    dpi: int = 100,
) -> Path:
    """KITTI relative errors against segment length, one line per method (the devkit's plots).

    Lengths without segments are left out of a method's line.

    Args:
        path: PNG file to write.
        results: method name -> :class:`~ltmvo.evaluation.metrics.KittiErrors`.
        title: figure title.
        size: (width, height) in pixels.
        dpi: rendering resolution.

    Returns:
        The path written.
    """
    if not results:
        raise ValueError("results: nothing to plot")
    fig = _figure(size, dpi)
    ax_t = fig.add_subplot(1, 2, 1)
    ax_r = fig.add_subplot(1, 2, 2)
    for name, errors in results.items():
        if not isinstance(errors, KittiErrors):
            raise TypeError(f"results[{name!r}]: expected KittiErrors, got {type(errors).__name__}")
        rows = [(length, e) for length, e in errors.per_length.items() if e.num_segments > 0]
        lengths = np.array([length for length, _ in rows], dtype=np.float64)
        ax_t.plot(lengths, [e.translation_percent for _, e in rows], marker="o", label=name)
        ax_r.plot(lengths, [e.rotation_deg_per_m for _, e in rows], marker="o", label=name)
    ax_t.set_xlabel("Path length (m)")
    ax_t.set_ylabel("Translation error (%)")
    ax_r.set_xlabel("Path length (m)")
    ax_r.set_ylabel("Rotation error (deg/m)")
    for ax in (ax_t, ax_r):
        ax.grid(True, linewidth=0.3)
        ax.legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
