"""Shared pieces of the benchmarks: the machine, timers, result rows, synthetic inputs.

Every benchmark module has ``run(options) -> Section``; :mod:`bench.run` prints the sections as one
table. A :class:`Ratio` is a quotient of two figures measured side by side in the same process (so
load from other processes on a shared machine affects both); a :class:`Figure` is an absolute
number that only means something together with :func:`machine_info`.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
# the real KITTI clip, where the tests find it (shared/data beside the project; never copied into it)
KITTI_ROOT = ROOT.parent / "shared" / "data" / "kitti_odometry"
# figures one benchmark measures and a later one divides by, within one run of bench/run.py
RESULTS: dict[str, Any] = {}


# --------------------------------------------------------------------------------------- results


@dataclass
class Ratio:
    """A dimensionless quotient with an optional target.

    Attributes:
        name: what is divided by what.
        value: the quotient (NaN when it could not be measured).
        target: ``"<= 1.1"``, ``">= 3"`` or ``""`` (no target).
        note: how it was measured (sizes, frame counts, deviations from the issue).
    """

    name: str
    value: float
    target: str = ""
    note: str = ""

    @property
    def verdict(self) -> str:
        """``"ok"``, ``"MISS"`` or ``""`` (no target, or no value)."""
        if not self.target or not np.isfinite(self.value):
            return ""
        op, bound = self.target.split()
        ok = self.value <= float(bound) if op == "<=" else self.value >= float(bound)
        return "ok" if ok else "MISS"


@dataclass
class Figure:
    """An absolute measurement: ``value`` in ``unit`` (only meaningful with the machine it came from)."""

    name: str
    value: float
    unit: str
    note: str = ""


@dataclass
class Section:
    """What one benchmark module reports."""

    title: str
    ratios: list[Ratio] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "title": self.title,
            "ratios": [{**r.__dict__, "verdict": r.verdict} for r in self.ratios],
            "figures": [f.__dict__ for f in self.figures],
            "notes": list(self.notes),
        }


@dataclass(frozen=True)
class Options:
    """What :mod:`bench.run` passes to every benchmark.

    Attributes:
        quick: fewer repeats and frames, smaller images where the full size is slow (a smoke check).
        device: where the networks run (CUDA when available, else the CPU).
        against: a git revision whose training step the ``training`` benchmark times beside this
            tree's (None: this tree's alone).
    """

    quick: bool
    device: torch.device
    against: str | None = None


# --------------------------------------------------------------------------------------- machine


def default_device() -> torch.device:
    """``cuda`` when a GPU is visible, else ``cpu``."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (or what :mod:`platform` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def thread_candidates() -> list[int]:
    """Thread counts worth trying: 1, half the cores and all of them."""
    return sorted({1, max(1, cores() // 2), cores()})


def choose_threads(device: torch.device, repeats: int = 3) -> tuple[int, dict[int, float]]:
    """The fastest thread count for small-model work on this machine right now, and the times.

    On a machine shared with other jobs, a parallel region waits for its slowest thread, and a
    thread whose core another process holds waits a scheduler time slice, so fewer threads can be
    much faster. The probe is what the benchmarks run most: a few streaming steps of the tiny
    model plus a mid-size convolution, timed round-robin for each candidate.
    """
    from ltmvo.agent import StreamingVO
    from ltmvo.config import experiment_preset
    from ltmvo.nn.vo_model import VOModel

    config = experiment_preset("two_stage", "tiny")
    torch.manual_seed(0)
    agent = StreamingVO.from_model_and_config(VOModel.from_config(config.model), config, device=device)
    frames = torch.rand(8, 3, config.data.height, config.data.width)
    conv = torch.nn.Conv2d(64, 64, 3, padding=1).to(device)
    x = torch.randn(1, 64, 96, 320, device=device)

    def probe() -> None:
        agent.reset(frames[0])
        for f in frames[1:]:
            agent.act(f)
        with torch.inference_mode():
            conv(x)

    candidates = thread_candidates()
    times: dict[int, list[float]] = {k: [] for k in candidates}
    for _ in range(repeats):
        for k in candidates:
            torch.set_num_threads(k)
            times[k].append(timed(probe, device))
    best = min(candidates, key=lambda k: median(times[k]))
    torch.set_num_threads(best)
    return best, {k: median(v) for k, v in times.items()}


def machine_info(device: torch.device) -> dict[str, Any]:
    """Where the figures come from: CPU, cores, torch, threads, load, and the GPU if one is used."""
    info: dict[str, Any] = {
        "cpu": cpu_model(),
        "cores": cores(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan"),
        "device": str(device),
    }
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
        info["gpu_memory_GiB"] = round(torch.cuda.get_device_properties(device).total_memory / 2**30, 1)
    return info


# --------------------------------------------------------------------------------------- timing


def sync(device: torch.device) -> None:
    """Wait for queued GPU work, so a wall-clock time covers it."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], Any], device: torch.device) -> float:
    """Seconds one call of ``fn`` takes (GPU work included)."""
    sync(device)
    start = time.perf_counter()
    fn()
    sync(device)
    return time.perf_counter() - start


def repeat(fn: Callable[[], Any], device: torch.device, *, repeats: int, warmup: int = 1) -> list[float]:
    """Seconds of ``repeats`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    return [timed(fn, device) for _ in range(repeats)]


def median(values: Sequence[float]) -> float:
    """The median, or NaN for no values."""
    return statistics.median(values) if values else float("nan")


# --------------------------------------------------------------------------------------- inputs


def kitti_like_K(height: int, width: int) -> torch.Tensor:
    """``[3, 3]`` float32 intrinsics of the synthetic source's convention (fx = 0.58 W, fy = 1.92 H)."""
    return torch.tensor(
        [[0.58 * width, 0.0, 0.5 * (width - 1)], [0.0, 1.92 * height, 0.5 * (height - 1)], [0.0, 0.0, 1.0]]
    )


def synthetic_frames(count: int, height: int, width: int, *, seed: int = 9) -> list[np.ndarray]:
    """``count`` consecutive rendered frames ``[H, W, 3]`` uint8 of a synthetic driving sequence.

    Rendered before any timing starts, so the benchmarks time the networks, not the renderer.
    """
    from envs.sources import SyntheticSource

    source = SyntheticSource(seed=seed, length=count, height=height, width=width)
    return [source.image(i) for i in range(count)]


# --------------------------------------------------------------------------------------- training


def stage1_step(
    model: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor], loss_config: Any
) -> torch.Tensor:
    """One stage-1 training step as :class:`~ltmvo.training.stage1.Stage1System` takes it.

    The model on the augmented inputs, L_full on the raw frames, backward, Adam step.
    """
    from ltmvo.losses.objectives import full_objective

    outputs = model(batch["frames_aug"])
    loss = full_objective(batch["frames"], outputs.disps, outputs.poses, batch["K"], loss_config)["total"]
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return loss.detach()


def snippet_batch(batch: int, frames: int, height: int, width: int, device: torch.device) -> dict[str, torch.Tensor]:
    """A stage-1 batch of rendered synthetic snippets, as ``envs.snippets.SnippetDataset`` collates it."""
    images = synthetic_frames(batch * frames, height, width)
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div(255.0)
    x = x.view(batch, frames, 3, height, width).contiguous().to(device)
    K = kitti_like_K(height, width).expand(batch, 3, 3).contiguous().to(device)
    return {"frames": x, "frames_aug": x.clone(), "K": K}


@functools.cache
def train_step_seconds(
    size: str,
    device_name: str,
    steps: int,
    batch: int = 2,
    frames: int = 7,
    height: int | None = None,
    width: int | None = None,
    warmup: int = 2,
) -> float:
    """Median seconds of a stage-1 training step (two-stage variant at a size preset), memoised.

    ``height`` / ``width`` override the preset's image size (the network width stays the preset's).
    ``warmup`` untimed steps come first.
    """
    from ltmvo.config import experiment_preset
    from ltmvo.nn.vo_model import VOModel

    device = torch.device(device_name)
    config = experiment_preset("two_stage", size)
    h, w = height or config.data.height, width or config.data.width
    torch.manual_seed(0)
    model = VOModel.from_config(config.model).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.optim.lr)
    data = snippet_batch(batch, frames, h, w, device)
    times = repeat(lambda: stage1_step(model, optimizer, data, config.loss), device, repeats=steps, warmup=warmup)
    return median(times)


# --------------------------------------------------------------------------------------- subprocesses


def run_worker(module: str, args: Sequence[str], timeout: float) -> dict[str, Any]:
    """Run ``python -m bench.<module> --worker ...`` in a fresh process and parse its last JSON line.

    Args:
        module: the module under ``bench``.
        args: its arguments after ``--worker``.
        timeout: seconds before the worker is killed.

    Returns:
        the worker's dict, or ``{"error": ...}`` when it failed or ran past ``timeout`` seconds.
    """
    command = [sys.executable, "-m", f"bench.{module}", "--worker", *args]
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path}
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s", "wall_s": time.perf_counter() - start}
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        return {"error": f"exit {done.returncode}: {' | '.join(tail)}", "wall_s": time.perf_counter() - start}
    result = json.loads(lines[-1])
    result["wall_s"] = time.perf_counter() - start
    return result
