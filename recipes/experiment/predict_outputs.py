"""What ``recipes/predict.py`` writes for one sequence, each file written whole or not at all.

    DIR/trajectories/<seq>.txt      the estimate, camera-to-world, P_0 = I (KITTI format; TUM
                                    format with the frames' timestamps for TUM sources)
    DIR/trajectories/<seq>_gt.txt   the ground truth in the first camera's frame, where known
    DIR/plots/<seq>_topdown.png     x-z view from above (camera axes: x right, z forward)
    DIR/plots/<seq>_3d.png          the same paths in 3-D; with ground truth both plots show the
                                    estimate Sim(3)-aligned to it (monocular VO has no scale)
    DIR/trajectories/<seq>_frames.txt  per pose, in order: its line in <seq>.txt (0-based), the
                                    source frame it belongs to (<frame>, below) and that frame's
                                    timestamp in seconds; ``#`` header line
    DIR/depth/<seq>/<frame>_disp.npy  float32 [H, W] sigmoid disparity of the depth net at the
                                    input's size (or --depth-size), bilinearly resized from the
                                    working size (--save-depth); <frame> is the source frame's own
                                    name: the image file's stem (KITTI's 000042), else its index
                                    in the video (6 digits), whatever --stride skips
    DIR/depth/<seq>/<frame>_disp.png  the same, colour-mapped (magma, per-frame range up to the
                                    95th percentile, as Monodepth2 shows it)
    DIR/depth/<seq>/<frame>_depth.png  uint16 depth x 256, KITTI's depth-map convention (0 = none),
                                    in the model's units (monocular: up to a scale; median-scale
                                    before comparing with metric depth)
    DIR/videos/<seq>.mp4            env.render() of every frame: the frame beside the top-down path
                                    (--video)

Every writer records the paths it wrote (:attr:`SequenceWriter.written`), so that a run's summary
lists exactly its own files.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import cv2
import numpy as np

from ltmvo.errors import DataError
from ltmvo.evaluation.metrics import align_trajectory
from ltmvo.evaluation.plots import plot_trajectories
from ltmvo.evaluation.trajectory import check_poses, write_trajectory
from ltmvo.files import atomic_write

__all__ = [
    "DEPTH_PNG_SCALE",
    "DISPARITY_PERCENTILE",
    "SequenceWriter",
    "colour_disparity",
    "depth_png",
    "plot_trajectories_3d",
]

DISPARITY_PERCENTILE = 95.0
#: KITTI's depth PNGs: uint16 values of depth x 256 (0 means no depth)
DEPTH_PNG_SCALE = 256.0


def depth_png(depth: np.ndarray) -> np.ndarray:
    """``[H, W]`` depth -> ``[H, W]`` uint16 depth x 256, rounded and clipped to 1..65535 (KITTI's convention)."""
    return np.clip(np.round(depth * DEPTH_PNG_SCALE), 1, np.iinfo(np.uint16).max).astype(np.uint16)


def _png(path: Path, image: np.ndarray) -> bytes:
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise DataError(f"{path}: OpenCV could not encode the image")
    return png.tobytes()


def colour_disparity(disparity: np.ndarray) -> np.ndarray:
    """``[H, W]`` disparity -> ``[H, W, 3]`` uint8 BGR (magma; min to the 95th percentile, clipped)."""
    low, high = float(np.min(disparity)), float(np.percentile(disparity, DISPARITY_PERCENTILE))
    scaled = (np.clip(disparity, low, high) - low) / max(high - low, 1e-12)
    return cv2.applyColorMap((scaled * 255.0).round().astype(np.uint8), cv2.COLORMAP_MAGMA)


def plot_trajectories_3d(path: Path, gt: np.ndarray | None, estimates: dict[str, np.ndarray], title: str) -> Path:
    """Camera positions of ``gt`` (``[N, 4, 4]`` or None) and ``estimates`` in 3-D, to a PNG (Agg, no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    paths = ({"Ground truth": gt} if gt is not None else {}) | estimates
    for name, poses in paths.items():
        pos = check_poses(poses, name)[:, :3, 3]
        style = {"color": "black", "linestyle": "--"} if name == "Ground truth" and gt is not None else {}
        ax.plot(pos[:, 0], pos[:, 2], pos[:, 1], label=name, linewidth=1.2, **style)
    everything = np.concatenate([check_poses(p, n)[:, :3, 3] for n, p in paths.items()])
    centre, span = everything.mean(axis=0), max(float(np.ptp(everything, axis=0).max()), 1e-3)
    ax.set_xlim(centre[0] - span / 2, centre[0] + span / 2)
    ax.set_ylim(centre[2] - span / 2, centre[2] + span / 2)
    ax.set_zlim(centre[1] + span / 2, centre[1] - span / 2)  # camera y points down
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_zlabel("y (m)")
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=fig.dpi)
    return atomic_write(path, buffer.getvalue())


class SequenceWriter:
    """The files of one sequence in ``out``; ``written`` lists them in the order they were written.

    Args:
        out: the run folder.
        name: the sequence's name (file stem).
    """

    def __init__(self, out: Path, name: str) -> None:
        self.out, self.name = Path(out), name
        self.written: list[Path] = []
        self._video: cv2.VideoWriter | None = None
        self._video_parts: tuple[Path, Path] | None = None

    def _done(self, path: Path) -> Path:
        self.written.append(path)
        return path

    def disparity(self, frame: str, disparity: np.ndarray, depth: np.ndarray) -> None:
        """One frame's ``[H, W]`` disparity (``<frame>_disp.npy``, float32, and colour-mapped
        ``<frame>_disp.png``) and its ``[H, W]`` depth (``<frame>_depth.png``, uint16 x 256)."""
        folder = self.out / "depth" / self.name
        array = np.ascontiguousarray(disparity, dtype=np.float32)
        self._done(atomic_write(folder / f"{frame}_disp.npy", lambda handle: np.save(handle, array)))
        for path, image in (
            (folder / f"{frame}_disp.png", colour_disparity(array)),
            (folder / f"{frame}_depth.png", depth_png(depth)),
        ):
            self._done(atomic_write(path, _png(path, image)))

    def video_frame(self, image: np.ndarray, fps: float) -> None:
        """Append ``[H, W, 3]`` uint8 RGB to the sequence's MP4 (opened at the first frame, ``fps``)."""
        if self._video is None:
            final = self.out / "videos" / f"{self.name}.mp4"
            final.parent.mkdir(parents=True, exist_ok=True)
            partial = final.with_name(f".{final.stem}.{os.getpid()}.partial.mp4")
            height, width = image.shape[:2]
            self._video = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
            if not self._video.isOpened():
                self._video = None
                raise DataError(f"{final}: OpenCV has no MP4 (mp4v) encoder in this build")
            self._video_parts = (partial, final)
        self._video.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))

    def close_video(self) -> None:
        """Finish the MP4 and move it into place (a run cut short leaves only its hidden partial file)."""
        if self._video is None or self._video_parts is None:
            return
        self._video.release()
        partial, final = self._video_parts
        os.replace(partial, final)
        self._video, self._video_parts = None, None
        self._done(final)

    def trajectories(self, trajectory: np.ndarray, gt: np.ndarray | None, stamps: np.ndarray | None) -> None:
        """The estimate (and the ground truth), TUM format where ``stamps`` are given, else KITTI."""
        fmt = "kitti" if stamps is None else "tum"
        folder = self.out / "trajectories"
        self._done(write_trajectory(folder / f"{self.name}.txt", trajectory, fmt, stamps))
        if gt is not None:
            self._done(write_trajectory(folder / f"{self.name}_gt.txt", gt, fmt, stamps))

    def frames(self, names: list[str], stamps: np.ndarray) -> None:
        """``trajectories/<seq>_frames.txt``: per pose its line, its source frame and timestamp (s)."""
        lines = ["# pose frame timestamp_s"]
        lines += [f"{i} {name} {stamp:.9f}" for i, (name, stamp) in enumerate(zip(names, stamps))]
        self._done(atomic_write(self.out / "trajectories" / f"{self.name}_frames.txt", "\n".join(lines) + "\n"))

    def plots(self, trajectory: np.ndarray, gt: np.ndarray | None, method: str) -> None:
        """Top-down and 3-D plots; with ground truth, the estimate Sim(3)-aligned to it where it can be."""
        label, title = method, self.name
        if gt is not None:
            try:
                trajectory = align_trajectory(gt, trajectory, align="sim3")[0]
                title = f"{self.name} (Sim(3)-aligned)"
            except DataError:  # the estimate does not move: nothing to align, shown as it is
                label = f"{method} (not aligned)"
        folder = self.out / "plots"
        self._done(plot_trajectories(folder / f"{self.name}_topdown.png", gt, {label: trajectory}, title=title))
        self._done(plot_trajectories_3d(folder / f"{self.name}_3d.png", gt, {label: trajectory}, title))
