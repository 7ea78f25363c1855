"""Inference on any source: stream it through ``VOSequenceEnv`` with :class:`~ltmvo.agent.StreamingVO`.

:func:`predict_sources` opens what ``--data``/``--root`` name (a video file or a folder of images
for ``--data video``, else the recipes' :func:`~recipes.experiment.data.build_data`), at the
checkpoint's working size; :func:`predict_sequence` streams one and writes its files
(:mod:`recipes.experiment.predict_outputs`); :func:`write_metrics` scores the sequences that have
ground truth with :func:`ltmvo.evaluation.score_trajectory`, as every evaluation does.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from envs.sources import ImageFolder, Resized, Source, Strided, TumRgbd, VideoFile, frame_names, origin_frames
from envs.vo_sequence import VOSequenceEnv
from ltmvo.agent import StreamingVO
from ltmvo.config import DataConfig
from ltmvo.errors import DataError
from ltmvo.evaluation import score_trajectory
from ltmvo.evaluation.blind import STRAIGHT_LINE, straight_line
from ltmvo.evaluation.results import ResultRow, results_markdown
from ltmvo.evaluation.scale import scale_errors
from ltmvo.evaluation.scoring import scores_to_json
from ltmvo.evaluation.trajectory import SYNC_MAX_DIFF, associate, detect_format, read_trajectory
from ltmvo.files import atomic_write
from ltmvo.nn.depth_net import disp_to_depth
from recipes.experiment.adapt import ADAPTED
from recipes.experiment.args import RecipeArgs
from recipes.experiment.data import WithGroundTruth, build_data
from recipes.experiment.intrinsics import Intrinsics
from recipes.experiment.metric_scale import RoadStream
from recipes.experiment.predict_outputs import SequenceWriter
from recipes.experiment.rerun_log import RerunRecording

__all__ = [
    "PREDICT_OUTPUTS",
    "Prediction",
    "frame_disparity",
    "open_frames",
    "predict_sequence",
    "predict_sources",
    "reference_poses",
    "working_data",
    "write_metrics",
]

# Top-level entries a prediction writes (the earlier ones replaced whole by --overwrite).
PREDICT_OUTPUTS = ("metrics.json", "trajectories", "plots", "depth", "videos", ADAPTED)
# The MP4's frame rate when the source's timestamps give none that is plausible.
DEFAULT_FPS = 10.0


@dataclass
class Prediction:
    """One streamed sequence: the estimate, the ground truth and the files written for it.

    Attributes:
        name: the source's name.
        trajectory: ``[N, 4, 4]`` estimated camera-to-world poses, P_0 = I.
        gt: ``[N, 4, 4]`` ground truth in the first camera's frame, or None.
        written: the files written for it, in order.
        metrics: the scores of :func:`ltmvo.evaluation.score_trajectory` (with ground truth only).
    """

    name: str
    trajectory: np.ndarray
    gt: np.ndarray | None
    written: list[Path] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)


def open_frames(root: Path, intrinsics: Intrinsics) -> Source:
    """A video file, or a folder of PNG/JPEG images, with the intrinsics the flags gave."""
    if Path(root).is_dir():
        return ImageFolder(root, **intrinsics.source_kwargs())
    return VideoFile(root, **intrinsics.source_kwargs())


def reference_poses(path: Path, source: Source) -> np.ndarray:
    """``[len(source), 4, 4]`` camera-to-world poses of ``source``'s frames from a trajectory file.

    A KITTI file holds one pose per frame, frame i on line i (a longer file, e.g. a whole
    sequence's ``poses/XX.txt`` for its first frames, gives its first ``len(source)``); a TUM
    file's poses go to the frames by timestamp (the nearest within 0.02 s, every frame matched).

    Raises:
        DataError: too few poses, or frames without a pose, naming the file.
    """
    fmt = detect_format(path)
    poses, stamps = read_trajectory(path, fmt)
    n = len(source)
    if fmt == "kitti":
        if len(poses) < n:
            raise DataError(f"{path}: {len(poses)} poses for the {n} frames of {source.name} (one a frame)")
        return poses[:n]
    max_diff = SYNC_MAX_DIFF["tum"]
    idx_ref, idx_frame = associate(stamps, source.timestamps, max_diff, method="tum")
    if idx_frame.size < n:
        times = source.timestamps
        raise DataError(
            f"{path}: {idx_frame.size} of the {n} frames of {source.name} have a pose within {max_diff:g} s "
            f"(the frames' timestamps run {times[0]:.3f}..{times[-1]:.3f} s, "
            f"the file's {stamps[0]:.3f}..{stamps[-1]:.3f})"
        )
    return poses[idx_ref[np.argsort(idx_frame)]]


def predict_sources(
    args: RecipeArgs, data: DataConfig, intrinsics: Intrinsics | None, gt: Path | None = None
) -> list[Source]:
    """The sources to stream, every ``data.stride``-th frame, at ``data``'s working size (K scaled).

    ``--data video`` takes a video file or an image folder (``intrinsics`` describes its camera),
    with ground truth from ``gt`` (:func:`reference_poses`, of every frame: the stride picks its
    poses as it picks the frames); the datasets and the synthetic scenes are the recipes' test
    sources (``--test``, ``--split``).
    """
    if data.source != "video":
        return build_data(args, data).test
    assert intrinsics is not None and data.root is not None  # the command line demands both
    source = open_frames(Path(data.root), intrinsics)
    if gt is not None:
        source = WithGroundTruth(source, reference_poses(gt, source), str(gt))
    if data.stride > 1:
        source = Strided(source, data.stride, name=f"{source.name}-every{data.stride}")
    if source.image_size != (data.height, data.width):
        source = Resized(source, data.height, data.width)
    return [source]


def _is_tum(source: Source) -> bool:
    while not isinstance(source, TumRgbd) and hasattr(source, "source"):
        source = source.source  # through Resized, Strided, WithGroundTruth
    return isinstance(source, TumRgbd)


def _fps(stamps: np.ndarray) -> float:
    steps = np.diff(stamps)
    rate = 1.0 / float(np.median(steps)) if steps.size else math.nan
    return rate if math.isfinite(rate) and 1.0 <= rate <= 240.0 else DEFAULT_FPS


def frame_disparity(model: torch.nn.Module, image: np.ndarray, device: torch.device) -> torch.Tensor:
    """The depth net's finest sigmoid disparity ``[1, 1, H, W]`` of one ``[H, W, 3]`` uint8 frame."""
    frames = torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1).float() / 255.0
    with torch.inference_mode():
        disps, _ = model.depth(frames[None, None])
    return disps[0][0, 0:1].float()


def _depth_maps(
    disparity: torch.Tensor, size: tuple[int, int], depth_range: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """``[1, 1, h, w]`` disparity -> ``([H, W]`` disparity, ``[H, W]`` depth) at ``size`` (bilinear,
    pixel-area convention: ``align_corners=False``), depth by :func:`~ltmvo.nn.depth_net.disp_to_depth`."""
    if tuple(disparity.shape[-2:]) != tuple(size):
        disparity = torch.nn.functional.interpolate(disparity, size=size, mode="bilinear", align_corners=False)
    _, depth = disp_to_depth(disparity, *depth_range)
    return disparity[0, 0].cpu().numpy(), depth[0, 0].cpu().numpy()


def predict_sequence(
    agent: StreamingVO,
    source: Source,
    out: Path,
    *,
    method: str,
    save_depth: bool = False,
    depth_size: tuple[int, int] | None = None,
    depth_range: tuple[float, float] = (0.1, 100.0),
    video: bool = False,
    quiet: bool = False,
    road: RoadStream | None = None,
    recording: RerunRecording | None = None,
) -> Prediction:
    """Stream ``source`` through the env with ``agent`` and write the sequence's files into ``out``.

    The env protocol is :func:`envs.evaluate.evaluate_agent`'s: the agent sees I_0 at reset and
    answers T^_{t-1->t} for every later frame. A bar over frames (frames/s) goes to stderr.

    Args:
        agent: the streaming model (its ``model.depth`` gives the disparities).
        source: the frames, at the agent's working size.
        out: the run folder.
        method: the estimate's label in the plots.
        save_depth: write every frame's disparity (``.npy`` and colour-mapped ``.png``) and depth
            (uint16 ``.png``), named after the source frame.
        depth_size: ``(H, W)`` of the saved maps; default the size of the source's own frames.
        depth_range: the ``(min_depth, max_depth)`` the model was trained with.
        video: write ``env.render()`` of every frame as ``videos/<seq>.mp4``.
        quiet: no progress bar.
        road: makes each step metric as it is streamed (``--camera-height``,
            :class:`recipes.experiment.metric_scale.RoadStream`); the depths are then written after
            the stream, times its median ratio of metres to model units. With ground truth the
            scores then include :func:`ltmvo.evaluation.scale.scale_errors` under
            ``"metric_scale"``. Without it, trajectory and depths keep the model's own, arbitrary,
            unit.
        recording: a Rerun recording that gets every frame, its depth and pose, and the paths.
    """
    writer = SequenceWriter(out, source.name)
    env = VOSequenceEnv(source, render_mode="rgb_array" if video else None)
    fps = _fps(source.timestamps)
    names = frame_names(source)
    size = depth_size or origin_frames(source)[0].image_size

    deferred: list[tuple[int, np.ndarray, torch.Tensor]] = []  # with road: written once its ratio is known

    def disparity_of(observation: dict[str, np.ndarray], index: int) -> torch.Tensor | None:
        """The frame's disparity where the depth is written or ``road`` needs it (None where neither
        does); its depth is written now, or after the stream with ``road``."""
        if not (save_depth or recording is not None or road is not None):
            return None
        disparity = frame_disparity(agent.model, observation["image"], agent.device)
        if save_depth or recording is not None:
            if road is not None:
                deferred.append((index, observation["image"], disparity))
            else:
                write_depth(index, observation["image"], disparity, 1.0)
        return disparity

    def write_depth(index: int, image: np.ndarray, disparity: torch.Tensor, metres_per_unit: float) -> None:
        if save_depth:
            disparity_map, depth_map = _depth_maps(disparity, size, depth_range)
            writer.disparity(names[index], disparity_map, depth_map * metres_per_unit)
        if recording is not None:
            depth = _depth_maps(disparity, image.shape[:2], depth_range)[1]
            recording.frame(source.name, index, image, depth * metres_per_unit, source.K)

    bar = tqdm(total=len(source), desc=source.name, unit="frame", file=sys.stderr, disable=quiet, dynamic_ncols=True)
    try:
        obs, info = env.reset()
        agent.reset(obs)
        disparity = disparity_of(obs, info["index"])
        if road is not None:
            road.reset(info["index"], disparity)
        bar.update(1)
        # each rendered view is written once the next one exists: the last frame's view is taken
        # after the final step, so that it shows the whole path
        pending = env.render() if video else None
        action, terminated = np.zeros(6, np.float32), False  # the first action answers I_0: ignored
        while not terminated:
            obs, _, terminated, _, info = env.step(action)
            if not terminated:
                action = np.asarray(agent.act(obs))
                disparity = disparity_of(obs, info["index"])
                if road is not None:
                    action = road.step(info["index"], disparity, action)
                bar.update(1)
            if video:
                view = env.render()
                if not terminated:
                    writer.video_frame(pending, fps)
                pending = view
        if video:
            writer.video_frame(pending, fps)
            writer.close_video()
    finally:
        bar.close()
        env.close()
    if road is not None:
        ratio = road.metres_per_unit
        for index, image, disparity in deferred:
            write_depth(index, image, disparity, ratio if math.isfinite(ratio) else 1.0)
    trajectory, gt = info["trajectory"].copy(), info.get("gt_trajectory")
    writer.trajectories(trajectory, gt, source.timestamps if _is_tum(source) else None)
    writer.frames(names, source.timestamps)
    writer.plots(trajectory, gt, method)
    if recording is not None:
        recording.sequence(source.name, trajectory, gt)
    metrics = score_trajectory(gt, trajectory) if gt is not None else {}
    if gt is not None and road is not None:
        metrics["metric_scale"] = {"depth_scale": road.metres_per_unit, **scale_errors(gt, trajectory)}
    return Prediction(source.name, trajectory, gt, writer.written, metrics)


def write_metrics(out: Path, predictions: Sequence[Prediction], method: str) -> tuple[Path | None, str]:
    """``out/metrics.json`` (sequence -> scores, NaN as null) of the predictions with ground truth,
    and their results table; ``(None, "")`` when none has ground truth.

    Beside each sequence's scores, under ``"straight_line"``, and as a row of the table: the blind
    straight line (:func:`~ltmvo.evaluation.blind.straight_line`, the true mean speed, no image),
    scored on the same poses.
    """
    scored = [p for p in predictions if p.gt is not None]
    if not scored:
        return None, ""
    lines = {p.name: score_trajectory(p.gt, straight_line(p.gt)) for p in scored}
    metrics = scores_to_json({p.name: {**p.metrics, STRAIGHT_LINE: lines[p.name]} for p in scored})
    path = atomic_write(out / "metrics.json", json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    rows = [ResultRow.from_scores(method, p.name, p.metrics) for p in scored if math.isfinite(p.metrics["ate_m"])]
    rows += [
        ResultRow.from_scores(STRAIGHT_LINE, name, line) for name, line in lines.items() if math.isfinite(line["ate_m"])
    ]
    return path, results_markdown(rows) if rows else ""


def working_data(args: RecipeArgs, trained: DataConfig) -> DataConfig:
    """The checkpoint's data settings (working size, snippet length) with this command line's
    source, root and stride."""
    return replace(trained, **args.overrides["data"])
