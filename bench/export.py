"""Exported streaming steps: the onnxruntime step against the eager one, at the tiny preset.

For each variant (baseline, one-layer, two-layer: ``"two_stage"``) a randomly initialised model
(timing does not depend on the weights) is exported to ONNX and TorchScript in memory, and four
runners stream the same rendered synthetic frames, one frame of each in turn so that all see the
same machine load:

- eager: :class:`~ltmvo.agent.StreamingVO`, the library's agent (the reference);
- eager module: :class:`~ltmvo.export.StepRunner` on the step module in PyTorch (the same graph as
  the files, with the runner's host-side bookkeeping);
- onnxruntime: the runner on an onnxruntime CPU session (intra-op threads = torch's threads);
- TorchScript: the runner on the traced module.

The ratios are medians of per-frame step times, each over the same frames. Everything runs on the
CPU, since the ONNX session uses onnxruntime's CPU provider. The largest difference of any runner's
6-vectors from the agent's over the stream is reported beside the ratios.
"""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np
import torch

from bench.common import Figure, Options, Ratio, Section, median, synthetic_frames, timed
from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.export.formats import eager_runner, step_metadata, to_bytes
from ltmvo.export.runner import ModuleBackend, OnnxBackend, StepRunner
from ltmvo.export.steps import build_step
from ltmvo.nn.vo_model import VOModel

VARIANTS = {"baseline": "baseline", "one_layer": "one_layer", "two_layer": "two_stage"}
CPU = torch.device("cpu")


def runners(variant: str, size: str = "tiny", *, seed: int = 0) -> tuple[dict[str, Any], dict[str, float], Any]:
    """The four runners of one preset (see the module docstring), the export times in seconds, the config."""
    config = experiment_preset(variant, size)
    torch.manual_seed(seed)
    model = VOModel.from_config(config.model).eval()
    n, image_size = config.data.snippet_length, (config.data.height, config.data.width)
    step = build_step(model, image_size)
    metadata = step_metadata(step, n)
    seconds = {}
    start = time.perf_counter()
    onnx_bytes = to_bytes(step, "onnx", metadata)
    seconds["onnx"] = time.perf_counter() - start
    start = time.perf_counter()
    script = torch.jit.load(io.BytesIO(to_bytes(step, "torchscript", metadata)))
    seconds["torchscript"] = time.perf_counter() - start
    found = {
        "eager": StreamingVO.from_model_and_config(model, config, device=CPU),
        "eager module": eager_runner(model, image_size=image_size, snippet_length=n),
        "onnxruntime": StepRunner(OnnxBackend(onnx_bytes, threads=torch.get_num_threads()), metadata, n),
        "TorchScript": StepRunner(ModuleBackend(script, step.inputs, step.outputs), metadata, n),
    }
    return found, seconds, config


def measure(variant: str, frames: int, size: str = "tiny") -> dict[str, Any]:
    """Per-frame seconds of each runner over ``frames`` frames after a reset, interleaved frame by frame.

    Returns:
        ``{"times": {runner: [seconds]}, "difference": {runner: max |vec - agent's vec|},
        "export_s": {format: seconds}, "config": the preset}``.
    """
    found, seconds, config = runners(variant, size)
    images = [{"image": image} for image in synthetic_frames(frames + 1, config.data.height, config.data.width)]
    for runner in found.values():
        runner.reset(images[0])
    times: dict[str, list[float]] = {name: [] for name in found}
    vectors: dict[str, list[np.ndarray]] = {name: [] for name in found}
    names = list(found)
    for t, observation in enumerate(images[1:]):
        for name in names[t % len(names) :] + names[: t % len(names)]:  # each runner first in turn
            vec = []
            act = found[name].act
            times[name].append(timed(lambda act=act, v=vec, o=observation: v.append(act(o)), CPU))
            vectors[name].append(vec[0])
    reference = np.stack(vectors["eager"])
    difference = {name: float(np.abs(np.stack(v) - reference).max()) for name, v in vectors.items() if name != "eager"}
    return {"times": times, "difference": difference, "export_s": seconds, "config": config}


def run(options: Options) -> Section:
    section = Section("export")
    frames = 30 if options.quick else 200
    warmup = 5  # the first steps of a session or a module run slower (allocation, first calls)
    for name, variant in VARIANTS.items():
        r = measure(variant, frames + warmup)
        times = {k: v[warmup:] for k, v in r["times"].items()}
        eager = median(times["eager"])
        cfg = r["config"]
        differences = ", ".join(f"{k} {v:.1e}" for k, v in r["difference"].items())
        section.ratios.append(
            Ratio(
                f"onnxruntime step / eager step, {name}, tiny",
                median(times["onnxruntime"]) / eager,
                "",
                f"medians of {frames} frames, interleaved; the eager step is StreamingVO.act; "
                f"largest 6-vector difference from it: {differences}",
            )
        )
        section.ratios.append(
            Ratio(
                f"onnxruntime step / eager step module, {name}, tiny",
                median(times["onnxruntime"]) / median(times["eager module"]),
                "",
                "the same graph in PyTorch and in onnxruntime, the same runner around both",
            )
        )
        section.ratios.append(
            Ratio(f"TorchScript step / eager step, {name}, tiny", median(times["TorchScript"]) / eager, "")
        )
        where = f"{cfg.data.height}x{cfg.data.width}, width {cfg.model.channel_scale}"
        for runner in ("eager", "onnxruntime"):
            section.figures.append(
                Figure(f"{runner} step, {name}, tiny ({where})", 1e3 * median(times[runner]), "ms", "CPU")
            )
        section.figures.append(Figure(f"ONNX export, {name}, tiny", r["export_s"]["onnx"], "s"))
    section.notes.append(
        "random initial weights; synthetic frames rendered before timing; all on the CPU "
        f"(onnxruntime's CPU provider, {torch.get_num_threads()} intra-op thread(s), as torch's)"
    )
    return section
