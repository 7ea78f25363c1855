"""Streaming inference: constant cost per frame, and the gain over re-running the snippet network.

The agent is :class:`~ltmvo.agent.StreamingVO` on a two-stage (two-layer) :class:`VOModel` with
random initial weights (timing does not depend on the weights), fed rendered synthetic frames as
``VOSequenceEnv`` observations (``{"image": [H, W, 3] uint8}``) at the model's size.

- Constant cost: the median step time over the last 11 frames of a long stream (frames 995..1005
  at the tiny preset) against the median over frames 5..15 of a fresh stream (a second agent on the
  same model) whose steps alternate with those last frames, so that both see the same machine load;
  the long stream's own frames 5..15, timed seconds or minutes earlier, are reported beside it.
- Re-running: the alternative to streaming is to run the 7-frame snippet network on the last 7
  frames for every new frame: DEnc on the 7 frames and the pose net on the snippet (the depth
  decoder, which poses do not need, is not run), T^_{t-1->t} = T^_{0->6} (T^_{0->5})^{-1}. It is
  timed in the same two windows of the same stream, interleaved with the agent's steps, so both
  see the same machine load; its own late/early ratio (the same work both times) shows the drift.
"""

from __future__ import annotations

import collections
from typing import Any

import numpy as np
import torch

from bench.common import Figure, Options, Ratio, Section, median, synthetic_frames, timed
from ltmvo.agent import StreamingVO
from ltmvo.config import ExperimentConfig, experiment_preset
from ltmvo.geometry import se3
from ltmvo.nn.resnet import fold_batchnorm
from ltmvo.nn.vo_model import VOModel

GPU_TARGET_FPS = 200.0  # streaming at 640x192 on an H100-class card


def build_agent(size: str, device: torch.device, *, seed: int = 0) -> tuple[StreamingVO, ExperimentConfig]:
    """A streaming agent on a randomly initialised two-stage model at a size preset."""
    config = experiment_preset("two_stage", size)
    torch.manual_seed(seed)
    model = VOModel.from_config(config.model)
    return StreamingVO.from_model_and_config(model, config, device=device), config


def to_input(image: np.ndarray, device: torch.device) -> torch.Tensor:
    """``[H, W, 3]`` uint8 -> ``[3, H, W]`` float in [0, 1] on ``device`` (the agent's conversion)."""
    return torch.from_numpy(image).to(device).permute(2, 0, 1).float() / 255.0


class SnippetRerun:
    """T^_{t-1->t} by running the snippet network on the last N frames for every new frame.

    Args:
        model: the two-layer model (eval mode).
        snippet_length: N.
        device: where the model is.
    """

    def __init__(self, model: VOModel, snippet_length: int, device: torch.device) -> None:
        self.model, self.n, self.device = model.eval(), snippet_length, device
        # the same inference-time folding as the streaming agent's, so both run the same networks
        self.depth_encoder = fold_batchnorm(model.depth_net.encoder)
        self.window: collections.deque[torch.Tensor] = collections.deque(maxlen=snippet_length)

    def push(self, image: np.ndarray) -> None:
        """Append a frame (``[H, W, 3]`` uint8) to the window of the last N frames."""
        self.window.append(to_input(image, self.device))

    @property
    def ready(self) -> bool:
        return len(self.window) == self.n

    def clear(self) -> None:
        self.window.clear()

    def step(self) -> np.ndarray:
        """``[4, 4]`` T^_{t-1->t} for the newest frame, from the whole window."""
        with torch.inference_mode():
            frames = torch.stack(list(self.window))[None]  # [1, N, 3, H, W]
            depth = self.depth_encoder(frames.flatten(0, 1))[-1].unflatten(0, (1, self.n))
            poses = self.model.pose_net(frames, depth)["abs"][0].double()  # T^_{0->t}, t = 1..N-1
            rel = poses[-1] @ se3.inverse(poses[-2])
        return rel.cpu().numpy()


def measure(size: str, length: int, device: torch.device, *, window: int = 11, rerun_stride: int = 1) -> dict[str, Any]:
    """Step times of one stream of ``length + 1`` frames (frame 0 resets), a fresh stream beside its
    end, and the snippet re-run in two windows.

    Args:
        size: size preset.
        length: index of the stream's last frame.
        device: where to run.
        window: frames per timing window: early = 5 .. 5+window-1, late = the last ``window`` frames.
        rerun_stride: time the re-run on every ``rerun_stride``-th frame of each window (it is slow).

    Returns:
        per-frame seconds: ``"stream"`` (all frames 1..length), ``"early"``, ``"late"`` (the long
        stream in the windows), ``"fresh"`` (a second agent, reset just before the late window, at its
        own frames 5 .. 5+window-1 while the long stream is at its last frames: same model, same
        moments), ``"rerun_early"``, ``"rerun_late"``; the windows and the config.
    """
    agent, config = build_agent(size, device)
    fresh = StreamingVO.from_model_and_config(agent.model, config, device=device)
    rerun = SnippetRerun(agent.model, config.data.snippet_length, device)
    n = config.data.snippet_length
    frames = synthetic_frames(length + 1, config.data.height, config.data.width)
    early = range(5, 5 + window)
    late = range(length - window + 1, length + 1)
    offset = late.start - early.start  # the fresh agent's frame k runs beside the long stream's frame k + offset
    if offset <= early.stop:
        raise ValueError(f"length: {length} frames leave no gap between the two windows of {window}")
    pushed = set(range(early.start - n + 1, early.stop)) | set(range(late.start - n + 1, late.stop))
    timed_rerun = {t for w in (early, late) for t in w[::rerun_stride]}

    agent.reset({"image": frames[0]})
    stream = [float("nan")]
    fresh_times: dict[int, float] = {}
    rerun_times: dict[int, float] = {}
    for t in range(1, length + 1):
        observation = {"image": frames[t]}
        stream.append(timed(lambda observation=observation: agent.act(observation), device))
        k = t - offset  # the fresh agent's frame index
        if k == 0:
            fresh.reset({"image": frames[0]})
        elif k > 0:
            own = {"image": frames[k]}
            fresh_times[k] = timed(lambda own=own: fresh.act(own), device)
        if t in pushed:
            if t - 1 not in pushed:
                rerun.clear()
            rerun.push(frames[t])
            if t in timed_rerun and rerun.ready:
                rerun_times[t] = timed(rerun.step, device)
    return {
        "stream": stream[1:],
        "early": [stream[t] for t in early],
        "late": [stream[t] for t in late],
        "fresh": [fresh_times[k] for k in early],
        "rerun_early": [rerun_times[t] for t in early if t in rerun_times],
        "rerun_late": [rerun_times[t] for t in late if t in rerun_times],
        "early_range": (early.start, early.stop - 1),
        "late_range": (late.start, late.stop - 1),
        "config": config,
    }


def _plans(options: Options) -> list[dict[str, Any]]:
    """Stream lengths: 1005 frames, except the paper preset on a CPU (about 0.4 s a frame there)."""
    cuda = options.device.type == "cuda"
    if options.quick:
        paper = {"length": 305, "window": 11, "stride": 1} if cuda else {"length": 30, "window": 6, "stride": 3}
        return [{"size": "tiny", "length": 305, "window": 11, "stride": 1}, {"size": "paper", **paper}]
    paper = {"length": 1005, "window": 11, "stride": 1} if cuda else {"length": 205, "window": 11, "stride": 2}
    return [{"size": "tiny", "length": 1005, "window": 11, "stride": 1}, {"size": "paper", **paper}]


def run(options: Options) -> Section:
    section = Section("streaming")
    for plan in _plans(options):
        size = plan["size"]
        r = measure(size, plan["length"], options.device, window=plan["window"], rerun_stride=plan["stride"])
        cfg = r["config"]
        e0, e1 = r["early_range"]
        l0, l1 = r["late_range"]
        early, late, fresh = median(r["early"]), median(r["late"]), median(r["fresh"])
        stream_in_windows = median(r["early"] + r["late"])
        rerun = median(r["rerun_early"] + r["rerun_late"])
        where = f"{size} ({cfg.data.height}x{cfg.data.width}, width {cfg.model.channel_scale})"
        short = "" if plan["length"] >= 1000 else f"; a {plan['length']}-frame stream (shorter than 1000 to save time)"
        section.ratios.append(
            Ratio(
                f"step time, frames {l0}..{l1} / frames {e0}..{e1}, {size}",
                late / fresh,
                "<= 1.1",
                f"medians; frames {e0}..{e1} of a fresh stream run interleaved with the long stream's last frames"
                f"{short}; the long stream's own frames {e0}..{e1}, earlier: {late / early:.2f}",
            )
        )
        drift = float("nan")
        if r["rerun_late"] and r["rerun_early"]:
            drift = median(r["rerun_late"]) / median(r["rerun_early"])
        section.ratios.append(
            Ratio(
                f"7-frame snippet re-run / streaming step, {size}",
                rerun / stream_in_windows,
                ">= 3",
                f"{len(r['rerun_early']) + len(r['rerun_late'])} re-runs interleaved with the stream; "
                f"re-run late/early {drift:.2f} (machine drift)",
            )
        )
        section.figures.append(
            Figure(
                f"streaming step, {where}",
                1e3 * median(r["stream"]),
                "ms",
                f"median of {len(r['stream'])} frames; {1.0 / median(r['stream']):.1f} frames/s",
            )
        )
        section.figures.append(
            Figure(
                f"streaming step frames {l0}..{l1}, {size}",
                1e3 * late,
                "ms",
                f"fresh stream's frames {e0}..{e1} beside them {1e3 * fresh:.1f} ms; "
                f"the long stream's frames {e0}..{e1} {1e3 * early:.1f} ms",
            )
        )
        section.figures.append(Figure(f"snippet re-run per frame, {size}", 1e3 * rerun, "ms"))
        if size == "paper" and options.device.type == "cuda":
            fps = 1.0 / median(r["stream"])
            section.ratios.append(
                Ratio(
                    f"streaming frames/s at {cfg.data.width}x{cfg.data.height} / {GPU_TARGET_FPS:.0f}",
                    fps / GPU_TARGET_FPS,
                    ">= 1",
                    f"{fps:.0f} frames/s; the target is for an H100-class card (the paper: 14.3 frames/s, TitanXP)",
                )
            )
    section.notes.append(
        "two-stage variant with random initial weights (timing does not depend on them); "
        "synthetic frames rendered before timing"
    )
    return section
