"""Pretraining the depth net on primitive scenes (supervised, exact depth), and its cache.

The procedural stand-in for the paper's ImageNet start of DEnc. The whole depth net (DEnc and its
decoder) of a size preset learns the depth of :mod:`~ltmvo.pretraining.primitive_scenes` images
with the scale-invariant log loss (:func:`~ltmvo.losses.scale_invariant.scale_invariant_log_loss`,
lambda 0.85) at each of its four scales, upsampled to the image, as Monodepth2 upsamples its
disparities for the photometric loss. Each image's target is its exact depth scaled to a median of
:data:`TARGET_MEDIAN_DEPTH`, so the net learns the shape of a scene, and a scale in the middle of
its output range (:func:`~ltmvo.nn.depth_net.disp_to_depth`: 0.1 to 100) from which the
self-supervised training that follows can move either way.

For a budget of minutes: a bank of ``bank`` rendered scenes (at 64x128 an image takes about 45 ms
to render, and a step of 16 about 80 ms on two threads), each drawn again through a new camera
response every time it is used (:func:`~ltmvo.pretraining.primitive_scenes.camera_response`); Adam
at ``lr``, halved at 3/4 of the steps. The held-out score is Abs Rel after median scaling on the
generator's ``held_out`` stream (its own texture bank), beside one constant depth per image.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from ltmvo.config import PROCEDURAL_INIT, SIZE_PRESETS, ConfigError, ModelConfig, size_preset
from ltmvo.evaluation.depth import evaluate_depth
from ltmvo.losses.scale_invariant import scale_invariant_log_loss
from ltmvo.nn.depth_net import DepthNet, disp_to_depth
from ltmvo.pretraining.arguments import check_integers
from ltmvo.pretraining.cache import cache_digest, cache_folder, cached
from ltmvo.pretraining.depth_checkpoint import DEPTH_FORMAT, save_pretrained_depth
from ltmvo.pretraining.primitive_scenes import GENERATOR_VERSION, MAX_DEPTH, PrimitiveScenes, camera_response

__all__ = [
    "DEPTH_STEPS",
    "DEPTH_LR",
    "DEPTH_BATCH",
    "DEPTH_BANK",
    "TARGET_MEDIAN_DEPTH",
    "DepthPretrainResult",
    "pretrain_depth_net",
    "held_out_abs_rel",
    "cached_pretrained_depth",
    "depth_pretraining_metadata",
    "resolve_depth_init",
]

DEPTH_STEPS = 2000
DEPTH_LR = 1e-3
DEPTH_BATCH = 16
DEPTH_BANK = 2000
"""Rendered scenes the training draws from."""
HELD_OUT_IMAGES = 64
TARGET_MEDIAN_DEPTH = 0.5
"""Each image's depth target is scaled to this median."""
VARIANCE_FOCUS = 0.85


@dataclass(frozen=True)
class DepthPretrainResult:
    """What :func:`pretrain_depth_net` returns.

    Attributes:
        model: the trained depth net (eval mode).
        held_out_abs_rel: Abs Rel after median scaling on the held-out images.
        constant_abs_rel: the same for one constant depth per image.
        train_loss: running loss of the last training steps.
        seconds: wall-clock time of rendering the bank and training.
    """

    model: DepthNet
    held_out_abs_rel: float
    constant_abs_rel: float
    train_loss: float
    seconds: float


def normalised_target(depth: torch.Tensor, valid: torch.Tensor, median: float = TARGET_MEDIAN_DEPTH) -> torch.Tensor:
    """``depth`` ``[B, 1, H, W]`` scaled per image to ``median`` over ``valid``."""
    medians = torch.stack([d[v].median() for d, v in zip(depth, valid, strict=True)])
    return depth * (median / medians).view(-1, 1, 1, 1)


def depth_loss(model: DepthNet, image: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """The scale-invariant log loss of every output scale, upsampled to the image, averaged."""
    disps, _ = model(image)
    losses = []
    for disp in disps:
        up = F.interpolate(disp, size=image.shape[-2:], mode="bilinear", align_corners=False)
        losses.append(scale_invariant_log_loss(disp_to_depth(up)[1], target, valid, VARIANCE_FOCUS))
    return torch.stack(losses).mean()


@torch.no_grad()
def held_out_abs_rel(model: DepthNet, data: PrimitiveScenes, count: int = HELD_OUT_IMAGES) -> tuple[float, float]:
    """Mean Abs Rel after median scaling (:func:`~ltmvo.evaluation.depth.evaluate_depth`) of
    ``model`` and of one constant depth per image, images ``0 .. count - 1`` of ``data``."""
    was_training = model.training
    model.eval()
    gts, preds = [], []
    for start in range(0, count, DEPTH_BATCH):
        sample = data.batch(range(start, min(start + DEPTH_BATCH, count)))
        gts += list(sample.depth[:, 0].numpy())
        preds += list(disp_to_depth(model(sample.image)[0][0])[1][:, 0].numpy())
    model.train(was_training)
    # every hit lies within MAX_DEPTH; the sky's 0 marks pixels without depth
    options = {"max_depth": 2 * MAX_DEPTH}
    ours = evaluate_depth(gts, preds, **options).mean.abs_rel
    constant = evaluate_depth(gts, [np.ones_like(gt) for gt in gts], **options).mean.abs_rel
    return ours, constant


def pretrain_depth_net(
    channel_scale: float,
    height: int,
    width: int,
    *,
    steps: int = DEPTH_STEPS,
    seed: int = 0,
    lr: float = DEPTH_LR,
    batch: int = DEPTH_BATCH,
    bank: int = DEPTH_BANK,
    depth_layers: int = 18,
    target_median_depth: float = TARGET_MEDIAN_DEPTH,
    progress: bool = True,
) -> DepthPretrainResult:
    """Train a depth net of ``channel_scale`` on primitive scenes of ``height`` x ``width``.

    Args:
        channel_scale: the depth net's channel multiplier.
        height: image height in pixels (a multiple of 32).
        width: image width in pixels (a multiple of 32).
        steps: optimisation steps.
        seed: seeds the initialisation, the scenes and the order of the draws.
        lr: Adam's initial learning rate.
        batch: images per step.
        bank: rendered scenes drawn from.
        depth_layers: ResNet depth of the encoder (18 or 34).
        target_median_depth: each image's depth target is scaled to this median.
        progress: show a tqdm bar with the running loss.

    Returns:
        the trained net and its held-out Abs Rel beside the constant depth's.
    """
    check_integers((("steps", steps, 1), ("batch", batch, 1), ("bank", bank, 1)))
    for name, value in (("lr", lr), ("target_median_depth", target_median_depth)):
        if not value > 0:
            raise ValueError(f"{name}: expected > 0, got {value!r}")
    start = time.perf_counter()
    torch.manual_seed(seed)
    model = DepthNet(depth_layers, channel_scale).train()
    scenes = PrimitiveScenes(height, width, seed=seed, augment=False, length=bank)
    images, depths = np.empty((bank, height, width, 3), np.float32), np.empty((bank, height, width), np.float32)
    for first in tqdm(range(0, bank, 64), desc="rendering primitive scenes", unit="x64", disable=not progress):
        drawn = scenes.batch(range(first, min(first + 64, bank)))
        images[first : first + 64] = drawn.image.permute(0, 2, 3, 1).numpy()
        depths[first : first + 64] = drawn.depth[:, 0].numpy()
    rng = np.random.default_rng([seed, 3])
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=[max(1, 3 * steps // 4)], gamma=0.5)
    running = None
    with tqdm(total=steps, desc="depth net on primitive scenes", unit="step", disable=not progress) as bar:
        for _ in range(steps):
            drawn = [camera_response(rng, images[i], depths[i]) for i in rng.integers(0, bank, batch)]
            image = torch.from_numpy(np.stack([d[0] for d in drawn])).permute(0, 3, 1, 2)
            depth = torch.from_numpy(np.stack([d[1] for d in drawn]))[:, None]
            valid = depth > 0
            loss = depth_loss(model, image, normalised_target(depth, valid, target_median_depth), valid)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            value = float(loss.detach())
            running = value if running is None else 0.98 * running + 0.02 * value
            bar.update(1)
            bar.set_postfix(loss=f"{running:.4f}", refresh=False)
    seconds = time.perf_counter() - start
    model.eval()
    ours, constant = held_out_abs_rel(model, PrimitiveScenes(height, width, seed=seed, split="held_out", augment=False))
    return DepthPretrainResult(model, ours, constant, float(running), seconds)


def _setting(
    preset: str,
    channel_scale: float,
    *,
    steps: int,
    seed: int,
    lr: float,
    batch: int,
    bank: int,
    depth_layers: int = 18,
    target_median_depth: float = TARGET_MEDIAN_DEPTH,
) -> dict[str, Any]:
    """Everything that determines a depth pretraining's weights, as plain values."""
    size = size_preset(preset)
    return {
        "preset": preset,
        "channel_scale": channel_scale,
        "depth_layers": depth_layers,
        "image_size": [size.height, size.width],
        "steps": steps,
        "seed": seed,
        "lr": lr,
        "batch": batch,
        "bank": bank,
        "target_median_depth": target_median_depth,
        "variance_focus": VARIANCE_FOCUS,
        "generator_version": GENERATOR_VERSION,
    }


def depth_pretraining_metadata(
    preset: str, channel_scale: float, result: DepthPretrainResult, **options: Any
) -> dict[str, Any]:
    """The plain entries a depth pretraining checkpoint records beside its weights (``options``: the
    keywords of :func:`pretrain_depth_net` it ran with: steps, seed, lr, batch, bank and, where not
    their defaults, depth_layers and target_median_depth)."""
    return {
        **_setting(preset, channel_scale, **options),
        "held_out_abs_rel": result.held_out_abs_rel,
        "constant_abs_rel": result.constant_abs_rel,
        "train_seconds": result.seconds,
    }


def cached_pretrained_depth(
    preset: str,
    channel_scale: float,
    steps: int = DEPTH_STEPS,
    seed: int = 0,
    cache_dir: str | PathLike[str] | None = None,
    *,
    lr: float = DEPTH_LR,
    batch: int = DEPTH_BATCH,
    bank: int = DEPTH_BANK,
    depth_layers: int = 18,
    progress: bool = True,
) -> Path:
    """The depth pretraining checkpoint for a preset's image size and a depth net of
    ``channel_scale``, trained on the first call and reused after (the cache of
    :mod:`~ltmvo.pretraining.cache`, keyed on every setting and the generator's version).

    Returns:
        the checkpoint's path (load it with :func:`~ltmvo.pretraining.depth_checkpoint.load_depth_init`,
        or set it as ``ModelConfig.depth_init``).
    """
    size = size_preset(preset)
    options = {"steps": steps, "seed": seed, "lr": lr, "batch": batch, "bank": bank, "depth_layers": depth_layers}
    setting = _setting(preset, channel_scale, **options)
    digest = cache_digest({**setting, "held_out": HELD_OUT_IMAGES})
    path = cache_folder(cache_dir) / f"depthnet-{preset}-{channel_scale:g}-{steps}steps-seed{seed}-{digest}.pt"

    def fill(path: Path) -> Path:
        result = pretrain_depth_net(channel_scale, size.height, size.width, **options, progress=progress)
        return save_pretrained_depth(
            path, result.model, depth_pretraining_metadata(preset, channel_scale, result, **options)
        )

    return cached(path, DEPTH_FORMAT, fill)


def resolve_depth_init(
    model: ModelConfig, height: int, width: int, *, cache_dir: str | PathLike[str] | None = None, progress: bool = True
) -> str | None:
    """The checkpoint file that :attr:`ModelConfig.depth_init` names, pretraining it if need be.

    ``"procedural"`` is this module's pretraining at the size preset of ``height`` x ``width``, the
    depth net's channel scale (``model.depth_net_channel_scale``) and ResNet depth, trained once by
    :func:`cached_pretrained_depth` and reused after; any other value is a file path, returned as
    is; None stays None.

    Raises:
        ConfigError: ``"procedural"`` at an image size that is no preset's.
    """
    if model.depth_init != PROCEDURAL_INIT:
        return model.depth_init
    for name, size in SIZE_PRESETS.items():
        if (size.height, size.width) == (height, width):
            scale, layers = model.depth_net_channel_scale, model.depth_layers
            return str(
                cached_pretrained_depth(name, scale, depth_layers=layers, cache_dir=cache_dir, progress=progress)
            )
    raise ConfigError(
        f"model.depth_init: {PROCEDURAL_INIT!r} pretrains at a size preset's image size "
        f"({', '.join(f'{n}: {s.height}x{s.width}' for n, s in SIZE_PRESETS.items())}), got {height}x{width}"
    )
