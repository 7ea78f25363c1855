"""Pretraining FlowNet-S on flying shapes, and a cache of the resulting pose-encoder checkpoints.

As FlowNetPytorch trains FlowNet-S on FlyingChairs: Adam (betas 0.9, 0.999), batch 8, the
multi-scale EPE of :func:`ltmvo.losses.flow.multiscale_epe` on every pixel, and the learning rate
halved three times. For a budget of minutes rather than days (RESULTS.md, "Measurements behind
implementation choices", gives the trials behind each):

- the learning rate starts at 2e-3, not 1e-4;
- the first half of the steps sees the pairs without photometric augmentation (as the
  simple-to-complex schedules of Mayer et al., 2018);
- the halvings come at 1/2, 2/3 and 5/6 of the steps, not at FlowNetPytorch's 1/3, 1/2 and 2/3
  (epochs 100, 150, 200 of 300).

Every step draws fresh pairs (indices k B ... (k+1) B - 1 of the training stream), so nothing
repeats; the held-out pairs are the generator's ``held_out`` stream (its own texture bank), with
augmentation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from ltmvo.config import PROCEDURAL_INIT, SIZE_PRESETS, ConfigError, ModelConfig, size_preset
from ltmvo.losses.flow import end_point_error, multiscale_epe
from ltmvo.nn.flownet_decoder import FlowNetS, upsample_flow
from ltmvo.pretraining.cache import cache_digest, cache_folder, cached
from ltmvo.pretraining.checkpoint import FORMAT, save_pretrained
from ltmvo.pretraining.flying_shapes import GENERATOR_VERSION, FlowPair, FlyingShapes

__all__ = [
    "DEFAULT_LR",
    "DEFAULT_BATCH",
    "DEFAULT_STEPS",
    "CLEAN_FRACTION",
    "HELD_OUT_PAIRS",
    "PretrainResult",
    "pretrain_flownet",
    "pretraining_step",
    "held_out_epe",
    "pretrained_metadata",
    "cached_pretrained_encoder",
    "PROCEDURAL",
    "resolve_pose_init",
]

DEFAULT_LR = 2e-3
DEFAULT_BATCH = 8
DEFAULT_STEPS = 4000
"""The default budget of optimiser steps (its time on a CPU: README, "Two commands")."""
CLEAN_FRACTION = 0.5
"""The share of the steps, at the start, without photometric augmentation."""
HELD_OUT_PAIRS = 64


@dataclass(frozen=True)
class PretrainResult:
    """What :func:`pretrain_flownet` returns.

    Attributes:
        model: the trained network (eval mode).
        held_out_epe: mean EPE in pixels on the held-out pairs, every pixel.
        zero_flow_epe: the same for a zero flow (the mean flow magnitude).
        train_epe: running EPE of the last training steps.
        seconds: wall-clock time of the training loop.
    """

    model: FlowNetS
    held_out_epe: float
    zero_flow_epe: float
    train_epe: float
    seconds: float


def pretraining_step(model: FlowNetS, optimizer: torch.optim.Optimizer, pair: FlowPair) -> tuple[float, float]:
    """One optimisation step on a batch; returns (loss, EPE in pixels of the full-size flow2)."""
    flows = model(pair.image1, pair.image2)
    loss = multiscale_epe(flows, pair.flow)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    with torch.no_grad():
        epe = end_point_error(upsample_flow(flows[0], pair.flow.shape[-2:]), pair.flow)
    return float(loss.detach()), float(epe)


@torch.no_grad()
def held_out_epe(
    model: FlowNetS, data: FlyingShapes, count: int = HELD_OUT_PAIRS, batch: int = DEFAULT_BATCH
) -> tuple[float, float]:
    """Mean EPE of ``model`` and of a zero flow over pairs ``0 .. count - 1`` of ``data`` (every pixel)."""
    was_training = model.training
    model.eval()
    epe = zero = 0.0
    for start in range(0, count, batch):
        pair = data.batch(range(start, min(start + batch, count)))
        n = pair.flow.shape[0]
        epe += n * float(end_point_error(model.flow(pair.image1, pair.image2), pair.flow))
        zero += n * float(torch.linalg.vector_norm(pair.flow, dim=1).mean())
    model.train(was_training)
    return epe / count, zero / count


def pretrain_flownet(
    width: float,
    height: int,
    image_width: int,
    *,
    steps: int = DEFAULT_STEPS,
    seed: int = 0,
    lr: float = DEFAULT_LR,
    batch: int = DEFAULT_BATCH,
    held_out: int = HELD_OUT_PAIRS,
    progress: bool = True,
) -> PretrainResult:
    """Train a FlowNet-S of ``width`` on flying-shapes pairs of ``height`` x ``image_width``.

    Args:
        width: channel multiplier of encoder and decoder.
        height: image height in pixels.
        image_width: image width in pixels.
        steps: optimisation steps.
        seed: seeds the initialisation and the data.
        lr: Adam's initial learning rate.
        batch: pairs per step.
        held_out: held-out pairs scored at the end.
        progress: show a tqdm bar with the running EPE.

    Returns:
        the trained network and its held-out EPE beside the zero-flow EPE.
    """
    for name, value in (("steps", steps), ("batch", batch), ("held_out", held_out)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    if not lr > 0:
        raise ValueError(f"lr: expected > 0, got {lr!r}")
    torch.manual_seed(seed)
    model = FlowNetS.of_width(width).train()
    augmented = FlyingShapes(height, image_width, seed=seed, length=steps * batch)
    clean = FlyingShapes(height, image_width, seed=seed, length=steps * batch, augment=False)
    clean_steps = int(CLEAN_FRACTION * steps)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, betas=(0.9, 0.999))
    milestones = sorted({max(1, steps // 2), max(1, 2 * steps // 3), max(1, 5 * steps // 6)})
    schedule = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=milestones, gamma=0.5)
    running = None
    start = time.perf_counter()
    with tqdm(total=steps, desc="FlowNet-S on flying shapes", unit="step", disable=not progress) as bar:
        for step in range(steps):
            data = clean if step < clean_steps else augmented
            pair = data.batch(range(step * batch, (step + 1) * batch))
            _, epe = pretraining_step(model, optimizer, pair)
            schedule.step()
            running = epe if running is None else 0.98 * running + 0.02 * epe
            bar.update(1)
            if step % 10 == 0 or step == steps - 1:
                bar.set_postfix(epe=f"{running:.2f}")
    seconds = time.perf_counter() - start
    model.eval()
    epe, zero = held_out_epe(model, FlyingShapes(height, image_width, seed=seed, split="held_out"), held_out, batch)
    return PretrainResult(model, epe, zero, float(running), seconds)


def _setting(preset: str, *, steps: int, seed: int, lr: float, batch: int) -> dict[str, Any]:
    """Everything that determines a pretraining's weights, as plain values."""
    size = size_preset(preset)
    return {
        "preset": preset,
        "width": size.channel_scale,
        "image_size": [size.height, size.width],
        "steps": steps,
        "seed": seed,
        "lr": lr,
        "batch": batch,
        "generator_version": GENERATOR_VERSION,
    }


def pretrained_metadata(
    preset: str, result: PretrainResult, *, steps: int, seed: int, lr: float, batch: int
) -> dict[str, Any]:
    """The plain entries a pretraining checkpoint records beside its weights."""
    return {
        **_setting(preset, steps=steps, seed=seed, lr=lr, batch=batch),
        "held_out_epe": result.held_out_epe,
        "zero_flow_epe": result.zero_flow_epe,
        "train_seconds": result.seconds,
    }


def cached_pretrained_encoder(
    preset: str,
    steps: int = DEFAULT_STEPS,
    seed: int = 0,
    cache_dir: str | PathLike[str] | None = None,
    *,
    lr: float = DEFAULT_LR,
    batch: int = DEFAULT_BATCH,
    progress: bool = True,
) -> Path:
    """The pretraining checkpoint for a preset, trained on the first call and reused after.

    The file name carries a hash of everything that determines the weights (generator version,
    preset, width, image size, steps, seed, learning rate, batch, held-out pairs), so a change of any
    of them trains anew. A cached file that cannot be read (a truncated copy) is moved aside, with a
    warning, and trained again. Processes that fill the same entry at once take turns
    (``fcntl.flock`` on ``<file>.lock``): the second waits and reuses what the first trained.

    Args:
        preset: ``"tiny"``, ``"paper"`` or ``"smoke"`` (:func:`ltmvo.config.size_preset`).
        steps: optimisation steps.
        seed: seeds initialisation and data.
        cache_dir: where checkpoints are kept (default ``~/.cache/ltmvo/pretraining``).
        lr: Adam's initial learning rate.
        batch: pairs per step.
        progress: show a tqdm bar while training.

    Returns:
        the checkpoint's path (load it with :func:`~ltmvo.pretraining.checkpoint.load_pose_init`,
        or set it as ``ModelConfig.pose_init``).
    """
    size = size_preset(preset)
    key = {**_setting(preset, steps=steps, seed=seed, lr=lr, batch=batch), "held_out": HELD_OUT_PAIRS}
    path = cache_folder(cache_dir) / f"flownets-{preset}-{steps}steps-seed{seed}-{cache_digest(key)}.pt"

    def fill(path: Path) -> Path:
        options = {"steps": steps, "seed": seed, "lr": lr, "batch": batch}
        result = pretrain_flownet(size.channel_scale, size.height, size.width, **options, progress=progress)
        metadata = pretrained_metadata(preset, result, steps=steps, seed=seed, lr=lr, batch=batch)
        return save_pretrained(path, result.model, metadata)

    return cached(path, FORMAT, fill)


#: The value of :attr:`ltmvo.config.ModelConfig.pose_init` that names this module's pretraining.
PROCEDURAL = PROCEDURAL_INIT


def resolve_pose_init(
    model: ModelConfig, height: int, width: int, *, cache_dir: str | PathLike[str] | None = None, progress: bool = True
) -> str | None:
    """The checkpoint file that :attr:`ModelConfig.pose_init` names, pretraining it if need be.

    ``"procedural"`` is this module's pretraining at the size preset of ``(height, width,
    model.channel_scale)``, trained once by :func:`cached_pretrained_encoder` and reused after; any other
    value is a file path, returned as is; None stays None. ``cache_dir``: as for
    :func:`cached_pretrained_encoder`.

    Raises:
        ConfigError: ``"procedural"`` at a size that is no preset's.
    """
    if model.pose_init != PROCEDURAL:
        return model.pose_init
    for name, size in SIZE_PRESETS.items():
        if (size.height, size.width, size.channel_scale) == (height, width, model.channel_scale):
            return str(cached_pretrained_encoder(name, cache_dir=cache_dir, progress=progress))
    raise ConfigError(
        f"model.pose_init: {PROCEDURAL!r} pretrains at a size preset's image size and width "
        f"({', '.join(f'{n}: {s.height}x{s.width}, width {s.channel_scale}' for n, s in SIZE_PRESETS.items())}), "
        f"got {height}x{width}, width {model.channel_scale}"
    )
