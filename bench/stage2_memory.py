"""Peak memory of one stage-2 training step against the window length, and of a stage-1 step.

A stage-2 step is what :class:`~ltmvo.training.stage2.Stage2System` does per batch:
:func:`~ltmvo.training.stage2.second_layer_poses` over the window (the recurrent chain, with its
graph), :func:`~ltmvo.training.stage2.long_term_loss` (the frame-by-frame warping losses and their
gradients with respect to the pose vectors), ``vecs.backward(grads)`` through the chain, and an Adam
step on the second layer. Its inputs are random tensors with the shapes and dtypes of a batch of
:class:`~ltmvo.training.feature_cache.CachedWindow` (uint8 images, float disparities, the first
layer's hidden states, PEnc and DEnc maps), at the paper preset's network width.

Each configuration runs in a fresh process (``python -m bench.stage2_memory --worker ...``):

- CPU: peak RSS (VmHWM, the kernel's high-water mark that ``ru_maxrss`` reports, but without what
  ``ru_maxrss`` inherits across ``execve`` from the forking parent) minus the RSS after setup
  (imports, the whole model as the stage-2 system holds it, the optimiser). The peak is reset to the
  current RSS at the baseline (``/proc/self/clear_refs``), since building the model peaks higher than
  some short steps; repeated runs then agree to about 1 MB. Adam's moment buffers are allocated after the baseline (a
  zero-gradient step, which moves no weight), so the peak is that of a steady-state step.
- CUDA: ``torch.cuda.max_memory_allocated`` minus ``memory_allocated`` after the same setup.

The window's inputs are created after the baseline, so they count in the peak: a GPU has to hold
them too. On CUDA every length runs at 192x640. On a CPU a stage-2 frame costs about 0.4 s at
192x640, so 385 and 769 frames would run past the two minutes a worker may take: the curve over
all four lengths runs at 48x160 (same networks and code, the feature grids of 48x160 images), 97
and 193 frames run at 192x640, and longer windows at 192x640 are extrapolated along the straight
line through those two (the 48x160 curve is what shows the growth is a straight line).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from typing import Any

import numpy as np
import torch

from bench.common import RESULTS, Figure, Options, Ratio, Section, kitti_like_K, run_worker

FRAMES = (97, 193, 385, 769)
TWELVE_GB = 12e9  # bytes: the 12 GB of the paper's GPU (a Titan-class card)
MB = 1e6


# --------------------------------------------------------------------------------------- worker


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _peak_rss_bytes() -> int:
    """The process's peak RSS: VmHWM where /proc has it, else ``ru_maxrss``.

    ``getrusage``'s ``ru_maxrss`` survives ``execve``: a worker forked from a parent with a larger
    RSS reports the parent's RSS at fork time as its own peak (a bench/run.py process holding 3 GB
    made a 300 MB step read as 2.3 GB). VmHWM belongs to the worker's own address space.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


class _Meter:
    """Peak memory since :meth:`start`, on the CPU (RSS) or a CUDA device (allocator)."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.base = 0
        self.peak_reset = True

    def start(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self.base = torch.cuda.memory_allocated(self.device)
            return
        # the peak RSS covers the process's whole life, setup included (building the model and the
        # probe pass peak above the baseline): Linux resets it to the current RSS on "5"
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
        except OSError:
            self.peak_reset = False
        self.base = _rss_bytes()

    def peak_increase(self) -> int:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            return torch.cuda.max_memory_allocated(self.device) - self.base
        return _peak_rss_bytes() - self.base


def _init_adam_state(optimizer: torch.optim.Optimizer) -> None:
    """Allocate Adam's moment buffers with a zero-gradient step (the update is exactly zero)."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = torch.zeros_like(p)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)


def _model(size: str, device: torch.device) -> tuple[Any, Any]:
    from ltmvo.config import experiment_preset
    from ltmvo.nn.vo_model import VOModel

    config = experiment_preset("two_stage", size)
    torch.manual_seed(0)
    return VOModel.from_config(config.model).to(device), config


def stage2_worker(
    frames: int, height: int, width: int, batch: int, device: torch.device, feature_size: tuple[int, int] | None = None
) -> dict[str, Any]:
    """Peak memory and time of one stage-2 step on a window of ``frames`` frames of ``height`` x ``width``.

    ``feature_size``: the image size whose feature grids (PEnc's and DEnc's) the cached maps get
    (default: ``height`` x ``width``); the CPU curve keeps the paper's grids with smaller images.
    """
    from ltmvo.training.stage2 import long_term_loss, second_layer_poses

    model, config = _model("paper", device)
    model.requires_grad_(False)
    second = model.pose_net.second
    second.requires_grad_(True)
    model.eval()
    second.train()
    optimizer = torch.optim.Adam(second.parameters(), lr=config.stage2.lr)
    n = config.data.snippet_length
    if (frames - 1) % (n - 1):
        raise ValueError(f"frames: expected M * {n - 1} + 1, got {frames}")
    snippets = (frames - 1) // (n - 1)
    # the grids of the networks on this image size, from one dummy pass (no gradient, before the baseline)
    with torch.no_grad():
        probe = torch.zeros(1, 3, *(feature_size or (height, width)), device=device)
        c1h, c1w = model.pose_net.encoder(probe, probe).shape[-2:]
        dh, dw = model.depth_net.encoder(probe)[-1].shape[-2:]
    del probe
    params = sum(p.numel() * p.element_size() for p in model.parameters())
    meter = _Meter(device)
    meter.start()
    _init_adam_state(optimizer)

    g = torch.Generator(device="cpu").manual_seed(0)
    window = {  # a collated batch of CachedWindow.as_dict(), as the DataLoader gives it
        "images": torch.randint(0, 256, (batch, frames, 3, height, width), dtype=torch.uint8, generator=g),
        "anchor_disps": torch.rand(batch, snippets, 1, height, width, generator=g) * 0.5 + 0.01,
        "first_hidden": torch.randn(batch, frames, second.first_hidden_channels, c1h, c1w, generator=g),
        "pose_features": torch.randn(batch, frames, second.pose_channels, c1h, c1w, generator=g),
        "depth_features": torch.randn(batch, frames, second.depth_channels, dh, dw, generator=g).relu(),
        "K": kitti_like_K(height, width).expand(batch, 3, 3).contiguous(),
    }
    window = {k: v.to(device) for k, v in window.items()}
    inputs = sum(v.numel() * v.element_size() for v in window.values())

    start = time.perf_counter()
    images = window["images"].float() / 255.0  # on the device, as Stage2System converts the cached uint8
    vecs = second_layer_poses(second, window, n)
    _, grads = long_term_loss(vecs.detach(), images, window["anchor_disps"], window["K"], config.loss)
    optimizer.zero_grad()
    vecs.backward(grads)
    optimizer.step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    seconds = time.perf_counter() - start
    return {
        "peak_bytes": meter.peak_increase(),
        "input_bytes": inputs,
        "param_bytes": params,
        "step_s": seconds,
        "grid": [int(c1h), int(c1w), int(dh), int(dw)],
        "peak_reset": meter.peak_reset,
    }


def stage1_worker(frames: int, height: int, width: int, batch: int, steps: int, device: torch.device) -> dict[str, Any]:
    """Peak memory and step time of stage-1 training (paper network width) on ``batch`` x ``frames``."""
    from bench.common import snippet_batch, stage1_step

    model, config = _model("paper", device)
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.optim.lr)
    params = sum(p.numel() * p.element_size() for p in model.parameters())
    data_cpu = snippet_batch(batch, frames, height, width, torch.device("cpu"))
    meter = _Meter(device)
    meter.start()
    _init_adam_state(optimizer)
    data = {k: v.to(device) for k, v in data_cpu.items()}
    if device.type == "cpu":
        data = {k: v.clone() for k, v in data.items()}  # a fresh batch, counted like the stage-2 window
    del data_cpu
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        stage1_step(model, optimizer, data, config.loss)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - start)
    inputs = sum(v.numel() * v.element_size() for v in data.values())
    return {
        "peak_bytes": meter.peak_increase(),
        "input_bytes": inputs,
        "param_bytes": params,
        "step_s": times,
        "peak_reset": meter.peak_reset,
    }


# --------------------------------------------------------------------------------------- driver


def _plan(options: Options) -> dict[str, Any]:
    """What to run where.

    CUDA: the whole curve at 192x640. CPU: one stage-2 frame costs about 0.4 s at 192x640 (the
    recurrent chain at the paper's width on its 3x10 grid, plus the warping loss), so 385 and 769
    frames would run past the two minutes a worker may take. The CPU runs the curve at 48x160 (the
    same networks and code; the feature grids are those of 48x160 images: 1x3 and 2x5) and 97 and
    193 frames at 192x640, from which 769 frames at 192x640 are extrapolated along a straight line.
    """
    if options.device.type == "cuda":
        return {"curve": ((192, 640), FRAMES), "paper": (), "stage1": (2, 3), "stage1_size": (192, 640), "timeout": 120}
    if options.quick:
        return {
            "curve": ((48, 160), FRAMES[:2]),
            "paper": (),
            "stage1": (1, 1),
            "stage1_size": (96, 320),
            "timeout": 90,
        }
    return {
        "curve": ((48, 160), FRAMES),
        "paper": FRAMES[:2],
        "stage1": (2, 1),
        "stage1_size": (192, 640),
        "timeout": 120,
    }


def _stage2(frames: int, size: tuple[int, int], options: Options, timeout: float) -> dict[str, Any]:
    args = [
        "stage2",
        "--frames",
        str(frames),
        "--height",
        str(size[0]),
        "--width",
        str(size[1]),
        "--batch",
        "2",
        "--device",
        str(options.device),
        "--threads",
        str(torch.get_num_threads()),
    ]
    return run_worker("stage2_memory", args, timeout)


def _line(points: dict[int, float]) -> tuple[float, float, float]:
    """Least-squares ``peak = a + b * frames`` over the points: (a, b, R^2)."""
    x = np.array(sorted(points), dtype=float)
    y = np.array([points[int(f)] for f in x])
    b, a = np.polyfit(x, y, 1)
    residual = y - (a + b * x)
    total = ((y - y.mean()) ** 2).sum()
    return float(a), float(b), float(1 - (residual**2).sum() / total) if total > 0 else float("nan")


def _size(size: tuple[int, int]) -> str:
    return f"{size[0]}x{size[1]}"


def run(options: Options) -> Section:
    plan = _plan(options)
    timeout = plan["timeout"]
    section = Section("stage-2 memory")
    what = "peak RSS increase" if options.device.type == "cpu" else "max_memory_allocated increase"
    curve_size, curve_frames = plan["curve"]
    runs: dict[tuple[tuple[int, int], int], dict[str, Any]] = {}
    for frames in curve_frames:
        runs[curve_size, frames] = _stage2(frames, curve_size, options, timeout)
    for frames in plan["paper"]:
        runs[(192, 640), frames] = _stage2(frames, (192, 640), options, timeout)
    batch1, steps1 = plan["stage1"]
    h1, w1 = plan["stage1_size"]
    s1_args = [
        "stage1",
        "--frames",
        "7",
        "--height",
        str(h1),
        "--width",
        str(w1),
        "--batch",
        str(batch1),
        "--steps",
        str(steps1),
        "--device",
        str(options.device),
        "--threads",
        str(torch.get_num_threads()),
    ]
    stage1 = run_worker("stage2_memory", s1_args, timeout)

    for (size, frames), r in runs.items():
        name = f"stage-2 step peak, {frames} frames, {_size(size)}"
        if "error" in r:
            section.figures.append(Figure(name, float("nan"), "MB", r["error"]))
            section.notes.append(f"{name}: failed ({r['error']})")
            continue
        grids = f"{r['grid'][0]}x{r['grid'][1]} / {r['grid'][2]}x{r['grid'][3]}"
        note = f"batch 2; window inputs {r['input_bytes'] / MB:.0f} MB; grids {grids}; step {r['step_s']:.1f} s"
        if not r.get("peak_reset", True):
            note += "; peak RSS could not be reset after setup: an upper bound"
        section.figures.append(Figure(name, r["peak_bytes"] / MB, "MB", note))

    def peaks(size: tuple[int, int]) -> dict[int, float]:
        return {f: r["peak_bytes"] for (s, f), r in runs.items() if s == size and "error" not in r}

    curve = peaks(curve_size)
    if len(curve) >= 2:
        ordered = sorted(curve)
        for a, b in zip(ordered, ordered[1:]):
            section.figures.append(
                Figure(
                    f"stage-2 growth per 96 frames, {a}->{b}, {_size(curve_size)}",
                    (curve[b] - curve[a]) / ((b - a) / 96) / MB,
                    "MB",
                )
            )
    if len(curve) >= 3:
        _, slope, r2 = _line(curve)
        section.ratios.append(
            Ratio(
                f"stage-2 peak vs frames: R^2 of a straight line, {_size(curve_size)}",
                r2,
                ">= 0.99",
                f"{len(curve)} lengths {min(curve)}..{max(curve)}; slope {slope * 96 / MB:.0f} MB per 96 frames",
            )
        )

    paper = peaks((192, 640))
    paper_note = ""
    if len(paper) >= 2:
        intercept, slope, _ = _line(paper)
        measured = sorted(paper)
        paper_note = f"extrapolated along the line through the measured {' and '.join(map(str, measured))} frames"
        for frames in FRAMES:
            if frames not in paper:
                section.figures.append(
                    Figure(
                        f"stage-2 step peak, {frames} frames, 192x640 (extrapolated)",
                        (intercept + slope * frames) / MB,
                        "MB",
                        paper_note,
                    )
                )
        section.figures.append(
            Figure(
                "stage-2 growth per 96 frames, 192x640",
                slope * 96 / MB,
                "MB",
                f"from {' and '.join(map(str, measured))} frames",
            )
        )
        paper = {f: paper.get(f, intercept + slope * f) for f in FRAMES}
    if 769 in paper:
        # the baseline held the weights on either device; the step needs them as well
        params = next((r["param_bytes"] for r in runs.values() if "param_bytes" in r), 0)
        need = paper[769] + params
        section.ratios.append(
            Ratio(
                "12 GB / stage-2 step at 769 frames, 192x640",
                TWELVE_GB / need,
                ">= 1",
                f"{need / MB:.0f} MB incl. {params / MB:.0f} MB of weights (the whole model, as the stage-2 system "
                f"holds it); CUDA context not counted" + (f"; {paper_note}" if paper_note else ""),
            )
        )
    else:
        section.notes.append("12 GB check: needs the 192x640 runs (not in --quick on a CPU)")

    if "error" in stage1:
        section.notes.append(f"stage-1 step failed: {stage1['error']}")
    else:
        tag = f"batch {batch1} x 7 frames, {_size((h1, w1))}"
        times = ", ".join(f"{t:.1f}" for t in stage1["step_s"])
        section.figures.append(
            Figure(f"stage-1 step peak, {tag}", stage1["peak_bytes"] / MB, "MB", f"paper width; step times {times} s")
        )
        if (h1, w1) == (192, 640) and batch1 == 2:
            RESULTS["paper_step_s"] = stage1["step_s"][-1]
        reference = paper.get(97) if (h1, w1) == (192, 640) else curve.get(97) if (h1, w1) == curve_size else None
        if reference is not None:
            extrapolated = (h1, w1) == (192, 640) and 97 not in peaks((192, 640))
            section.ratios.append(
                Ratio(
                    f"peak: stage-2 at 97 frames (batch 2) / stage-1 at 7 frames ({tag})",
                    reference / stage1["peak_bytes"],
                    "",
                    what + ("; stage 2 extrapolated" if extrapolated else ""),
                )
            )
        else:
            section.notes.append(
                f"stage-2 / stage-1 ratio: stage 1 ran at {_size((h1, w1))} ({tag}) to keep "
                "--quick short, and no stage-2 run at that size"
            )
    section.notes.append(
        f"memory: {what} over the setup (imports, model, optimiser) in a fresh process per run, "
        "Adam's buffers included; random inputs shaped like a CachedWindow batch, paper network "
        "width"
    )
    if options.device.type == "cpu" and options.quick:
        section.notes.append("CPU --quick: 97 and 193 frames at 48x160 only, stage 1 at 96x320 batch 1")
    elif options.device.type == "cpu":
        section.notes.append(
            "CPU: the length curve runs at 48x160 (same networks, grids of 48x160 images) since 385 and 769 frames "
            "at 192x640 take over 2 minutes per step here; at 192x640 the 97- and 193-frame steps are measured and "
            "longer windows extrapolated (a straight line, as the 48x160 curve shows)"
        )
    return section


def _worker_main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--worker", choices=["stage2", "stage1"], required=True)
    parser.add_argument("--frames", type=int, required=True)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--steps", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--feature-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    args = parser.parse_args()
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.worker == "stage2":
        out = stage2_worker(args.frames, args.height, args.width, args.batch, device, args.feature_size)
    else:
        out = stage1_worker(args.frames, args.height, args.width, args.batch, args.steps, device)
    print(json.dumps(out))


if __name__ == "__main__":
    _worker_main()
