"""Efficiency: how much of the machine's measured compute ceiling the networks reach.

- Ceiling: the best throughput of a large fp32 matmul and of a representative conv (3x3,
  128 -> 128 channels, as in the ResNet-18 encoder at the paper's size), measured in this process
  before and after the model timings; the larger value is the ceiling.
- Streaming inference at 640x192 (paper preset): FLOPs per frame counted with
  ``torch.utils.flop_counter.FlopCounterMode`` over one anchor cycle (N-1 = 6 frames: the first frame
  after an anchor encodes one pair instead of two), frames/s measured, and their product as a fraction
  of the ceiling. The counter counts matmuls and convolutions, not elementwise work or ``grid_sample``.
- Settings tried for streaming, each on its own agent, timed round-robin frame by frame so that
  load from other processes hits them alike: the agent as it is, the model in ``channels_last``,
  other thread counts (CPU, also with ``channels_last``), ``torch.compile`` of the encoders (not in
  ``--quick``: compiling takes half a minute or more on a CPU), bf16 autocast (CUDA, also with
  ``channels_last``). One frame's network work (DEnc + two PEnc pairs) is also timed with autograd
  on, under ``no_grad`` and under ``inference_mode``. The fastest setting is kept (for the frames/s
  and the fraction of the ceiling) when it is at least 5 % faster than the agent as it is.
- Training at the tiny preset: stage-1 steps (batch 2 x 7 frames, L_full, Adam) per second, with the
  thread counts tried the same way. ``channels_last`` is not tried for training: channels-last inputs
  made torch 2.13's CPU conv backward crash intermittently (see ``ltmvo.nn.vo_model``).
"""

from __future__ import annotations

import contextlib
import copy
import os
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from bench.common import (
    RESULTS,
    Figure,
    Options,
    Ratio,
    Section,
    median,
    snippet_batch,
    stage1_step,
    synthetic_frames,
    thread_candidates,
    timed,
)
from bench.streaming import build_agent, to_input
from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel

KEEP_IF_FASTER = 0.95


def count_flops(fn: Callable[[], Any]) -> int:
    """FLOPs of one call of ``fn`` as ``FlopCounterMode`` counts them (matmuls, convolutions)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def ceiling(device: torch.device, repeats: int) -> dict[str, float]:
    """Best FLOP/s of a large fp32 matmul and of a representative 3x3 conv on ``device``."""
    cuda = device.type == "cuda"
    n = 8192 if cuda else 2048
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    conv = torch.nn.Conv2d(128, 128, 3, padding=1).to(device)
    x = torch.randn(16 if cuda else 1, 128, 96 if cuda else 48, 320 if cuda else 160, device=device)
    out: dict[str, float] = {}
    with torch.inference_mode():
        for name, fn in (("matmul", lambda: a @ b), ("conv", lambda: conv(x))):
            flops = count_flops(fn)
            fn()  # warm-up
            best = min(timed(fn, device) for _ in range(repeats))
            out[name] = flops / best
    return out


@contextlib.contextmanager
def fresh_inductor_cache() -> Iterator[None]:
    """A new, temporary inductor cache (unless the user set one), so compile times are cold times."""
    if "TORCHINDUCTOR_CACHE_DIR" in os.environ:
        yield
        return
    with tempfile.TemporaryDirectory(prefix="ltmvo-bench-inductor-") as cache:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = cache
        try:
            yield
        finally:
            del os.environ["TORCHINDUCTOR_CACHE_DIR"]


def _compile_encoders(agent: StreamingVO) -> None:
    """Compile the two encoders a reset agent runs: PEnc and its folded DEnc copy (made at reset)."""
    # the encoders are plain feed-forward stacks with fixed shapes; the recurrent cells carry Python state
    agent.model.pose_net.encoder.compile()
    if agent.depth_encoder is not None:
        agent.depth_encoder.compile()


def _variants(base: StreamingVO, config: Any, options: Options, threads: int) -> dict[str, dict[str, Any]]:
    """Agents to compare: name -> {"agent", "threads", "context", "after_reset"}."""
    device = options.device
    variants: dict[str, dict[str, Any]] = {"as is": {"agent": base, "threads": threads}}
    cl_model = copy.deepcopy(base.model).to(memory_format=torch.channels_last)
    variants["channels_last"] = {
        "agent": StreamingVO.from_model_and_config(cl_model, config, device=device),
        "threads": threads,
    }
    channels_last = variants["channels_last"]["agent"]
    if device.type == "cpu":
        for k in thread_candidates():
            if k != threads:
                variants[f"{k} threads"] = {"agent": copy.deepcopy(base), "threads": k}
                variants[f"channels_last, {k} threads"] = {"agent": copy.deepcopy(channels_last), "threads": k}
    if device.type == "cuda":

        def bf16() -> contextlib.AbstractContextManager[None]:
            return torch.autocast("cuda", dtype=torch.bfloat16)

        variants["bf16 autocast"] = {"agent": copy.deepcopy(base), "threads": threads, "context": bf16}
        variants["channels_last, bf16 autocast"] = {
            "agent": copy.deepcopy(channels_last),
            "threads": threads,
            "context": bf16,
        }
    if not options.quick:
        compiled = StreamingVO.from_model_and_config(copy.deepcopy(base.model), config, device=device)
        variants["torch.compile (encoders)"] = {"agent": compiled, "threads": threads, "after_reset": _compile_encoders}
    return variants


def _act(variant: dict[str, Any], observation: dict[str, np.ndarray]) -> None:
    context = variant.get("context")
    if context is None:
        variant["agent"].act(observation)
    else:
        with context():
            variant["agent"].act(observation)


def streaming(options: Options, section: Section) -> None:
    device = options.device
    threads = torch.get_num_threads()
    cycle = 6
    frames_timed = (3 if options.quick else 2 * cycle) * (10 if device.type == "cuda" else 1)
    warmup = 1 if options.quick else 3
    base, config = build_agent("paper", device)
    frames = synthetic_frames(warmup + frames_timed + cycle + 1, config.data.height, config.data.width)
    variants = _variants(base, config, options, threads)
    thread_counts = sorted({v["threads"] for v in variants.values()})
    repeats = 3 if options.quick else 5

    def ceilings() -> dict[int, dict[str, float]]:
        out = {}
        for k in thread_counts:
            torch.set_num_threads(k)
            out[k] = ceiling(device, repeats)
        torch.set_num_threads(threads)
        return out

    peak = ceilings()
    failed: dict[str, str] = {}
    times: dict[str, list[float]] = {name: [] for name in variants}
    for name, v in variants.items():
        torch.set_num_threads(v["threads"])
        start = time.perf_counter()
        try:
            v["agent"].reset({"image": frames[0]})
            if "after_reset" in v:
                v["after_reset"](v["agent"])  # compiling happens in the first frames
            for t in range(1, warmup + 1):
                _act(v, {"image": frames[t]})
        except Exception as error:  # torch.compile may not work here: report it, keep going
            failed[name] = f"{type(error).__name__}: {str(error).splitlines()[0][:160]}"
            traceback.print_exc(limit=2)
        v["warmup_s"] = time.perf_counter() - start
    torch.set_num_threads(threads)
    for name in failed:
        variants.pop(name)
        times.pop(name)
    for t in range(warmup + 1, warmup + 1 + frames_timed):
        observation = {"image": frames[t]}
        for name, v in variants.items():
            torch.set_num_threads(v["threads"])
            times[name].append(timed(lambda v=v, observation=observation: _act(v, observation), device))
    torch.set_num_threads(threads)
    after = ceilings()
    peak = {k: {op: max(peak[k][op], after[k][op]) for op in peak[k]} for k in peak}

    # FLOPs of one anchor cycle of the agent as it is, continuing its stream
    start_t = warmup + 1 + frames_timed
    flops = count_flops(lambda: [base.act({"image": frames[start_t + i]}) for i in range(cycle)]) / cycle

    per_frame = {name: float(np.mean(ts)) for name, ts in times.items()}
    default = per_frame["as is"]
    best = min(per_frame, key=per_frame.get)
    kept = best if per_frame[best] < KEEP_IF_FASTER * default else "as is"
    for name, value in per_frame.items():
        extra = ""
        if "compile" in name:
            took = variants[name]["warmup_s"]
            extra = f"; reset + first {warmup} frames (compiling) took {took:.1f} s"
        note = f"{1e3 * value:.0f} ms/frame, mean of {len(times[name])} frames{extra}"
        section.figures.append(Figure(f"streaming 640x192, {name}", 1.0 / value, "frames/s", note))
    for name, why in failed.items():
        section.notes.append(f"streaming setting '{name}' failed: {why}")
    fps = 1.0 / per_frame[kept]
    kept_threads = variants[kept]["threads"]
    top = peak[kept_threads]
    best_op = max(top.values())
    section.figures.append(
        Figure(
            "FLOPs per streaming frame, 640x192",
            flops / 1e9,
            "GFLOP",
            "FlopCounterMode over one anchor cycle of 6 frames",
        )
    )
    for k in thread_counts:
        size = "8192" if device.type == "cuda" else "2048"
        section.figures.append(
            Figure(
                f"ceiling: fp32 matmul {size}^3, {k} thread(s)",
                peak[k]["matmul"] / 1e9,
                "GFLOP/s",
                "best of repeats, before and after the model timings",
            )
        )
        section.figures.append(
            Figure(f"ceiling: 3x3 conv 128->128, {k} thread(s)", peak[k]["conv"] / 1e9, "GFLOP/s", "best of repeats")
        )
    achieved = flops * fps
    section.ratios.append(
        Ratio(
            "streaming 640x192 FLOP/s / machine ceiling",
            achieved / best_op,
            ">= 0.3",
            f"{achieved / 1e9:.1f} GFLOP/s achieved ({kept}, {kept_threads} thread(s)); "
            f"ceiling {best_op / 1e9:.0f} GFLOP/s (max of matmul, conv at the same threads); "
            f"vs matmul {achieved / top['matmul']:.2f}, vs conv {achieved / top['conv']:.2f}",
        )
    )
    for name in per_frame:
        if name != "as is":
            section.ratios.append(
                Ratio(
                    f"streaming 640x192 time per frame: as is / {name}",
                    default / per_frame[name],
                    "",
                    "> 1: the setting is faster",
                )
            )
    section.notes.append(
        f"streaming settings kept: {kept}"
        + ("" if kept != "as is" else f" (none was >= {100 * (1 - KEEP_IF_FASTER):.0f} % faster)")
    )
    RESULTS["paper_stream_fps"] = fps
    RESULTS["ceiling"] = {k: max(v.values()) for k, v in peak.items()}


def grad_modes(options: Options, section: Section) -> None:
    """One frame's network work at 640x192 with autograd on, under no_grad and under inference_mode."""
    device = options.device
    config = experiment_preset("two_stage", "paper")
    torch.manual_seed(0)
    model = VOModel.from_config(config.model).to(device).eval()
    images = synthetic_frames(3, config.data.height, config.data.width)
    anchor, previous, frame = (to_input(im, device)[None] for im in images)

    def work() -> None:
        model.depth_net.encoder(frame)
        model.pose_net.encoder(previous, frame)
        model.pose_net.encoder(anchor, frame)

    modes = {"autograd on": torch.enable_grad, "no_grad": torch.no_grad, "inference_mode": torch.inference_mode}
    times: dict[str, list[float]] = {name: [] for name in modes}
    for _ in range(1):
        for mode in modes.values():
            with mode():
                work()
    for _ in range(2 if options.quick else 4):
        for name, mode in modes.items():
            with mode():
                times[name].append(timed(work, device))
    base = median(times["autograd on"])
    for name in modes:
        section.figures.append(
            Figure(
                f"one frame's DEnc + 2 PEnc pairs, {name}",
                1e3 * median(times[name]),
                "ms",
                f"{base / median(times[name]):.2f}x of autograd on",
            )
        )


def training(options: Options, section: Section) -> None:
    """Stage-1 training snippets/s at the tiny preset, per thread count."""
    device = options.device
    config = experiment_preset("two_stage", "tiny")
    torch.manual_seed(0)
    model = VOModel.from_config(config.model).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.optim.lr)
    batch = snippet_batch(
        config.data.batch_size, config.data.snippet_length, config.data.height, config.data.width, device
    )
    threads = torch.get_num_threads()
    others = [k for k in thread_candidates() if k != threads] if device.type == "cpu" and not options.quick else []
    settings = [threads] + others

    def step() -> None:
        stage1_step(model, optimizer, batch, config.loss)

    for _ in range(1 if options.quick else 2):
        step()
    times: dict[int, list[float]] = {k: [] for k in settings}
    for _ in range(3 if options.quick else 8):
        for k in settings:
            torch.set_num_threads(k)
            times[k].append(timed(step, device))
    torch.set_num_threads(threads)
    flops = count_flops(step)
    b = config.data.batch_size
    best = min(settings, key=lambda k: median(times[k]))
    kept = best if median(times[best]) < KEEP_IF_FASTER * median(times[threads]) else threads
    for k in settings:
        section.figures.append(
            Figure(
                f"training snippets/s, tiny, {k} thread{'s' if k > 1 else ''}",
                b / median(times[k]),
                "snippets/s",
                f"step {1e3 * median(times[k]):.0f} ms (batch {b} x 7 frames, median of {len(times[k])})",
            )
        )
    section.figures.append(
        Figure("FLOPs per training step, tiny", flops / 1e9, "GFLOP", "forward + backward, convs and matmuls only")
    )
    RESULTS["tiny_step_s"] = median(times[kept])
    RESULTS["tiny_step_flops"] = flops
    RESULTS["tiny_threads_kept"] = kept


def run(options: Options) -> Section:
    section = Section("efficiency")
    training(options, section)
    grad_modes(options, section)
    with fresh_inductor_cache():
        streaming(options, section)
    flops, step, kept = RESULTS.get("tiny_step_flops"), RESULTS.get("tiny_step_s"), RESULTS.get("tiny_threads_kept")
    top = RESULTS.get("ceiling", {}).get(kept)
    if flops and step and top:
        section.ratios.append(
            Ratio(
                "training (tiny) FLOP/s / machine ceiling",
                flops / step / top,
                "",
                "no target: the tiny step is dominated by L_full's warps, which are not FLOPs the counter sees",
            )
        )
    if options.quick:
        section.notes.append("--quick: torch.compile and other thread counts for training not tried")
    return section
