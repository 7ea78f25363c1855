"""What stage 1 sees, as TensorBoard images: the target, its synthesis, the disparity, the auto-mask.

Every ``every`` training steps :class:`ImageLog` reruns the model, without gradients and in eval
mode, on the first snippet of the batch and logs four images of its middle frame t = N // 2 (the
target of L_A, with both neighbours as sources for N >= 3):

- ``images/target``: I_t, ``[3, H, W]`` in [0, 1];
- ``images/synthesised``: per pixel, the source warped into the target view
  (:func:`ltmvo.geometry.camera.inverse_warp` with the finest-scale depth D_t and the pose net's
  T_{t->s}) whose photometric error is the smaller, the one the loss's minimum takes;
- ``images/disparity``: the finest-scale sigmoid disparity divided by its maximum, ``[1, H, W]``;
- ``images/automask``: 1 where the loss keeps the pixel, 0 where an unwarped source already
  explains the target better than every warped one (Monodepth2's auto-mask, as
  :func:`ltmvo.losses.photometric.min_reprojection` defines it under the step's loss settings:
  all ones while auto-masking is off).

Pose convention: ``rel[:, t]`` is T_{t->t+1}, so source t+1 warps with it and source t-1 with
``rel[:, t-1]^-1`` (see :mod:`ltmvo.losses.objectives`). Only the global-zero rank logs, only into
TensorBoard loggers, and only for a :class:`SnippetSystem` (stage 1's; stage 2 logs its scalars).
The callback draws no numbers from the global generators (its tie-breaking noise has its
own generator, seeded by the step), so a run with it trains exactly as one without.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import Callback
from pytorch_lightning.loggers import TensorBoardLogger

from ltmvo.config import LossConfig
from ltmvo.geometry import se3
from ltmvo.geometry.camera import inverse_warp
from ltmvo.losses.photometric import identity_errors, min_reprojection, photometric_error
from ltmvo.nn.depth_net import disp_to_depth
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.snippet_batch import split_batch

__all__ = ["IMAGE_NAMES", "ImageLog", "SnippetSystem", "snippet_images", "view_images"]

#: The logged images, each under ``{tag}/{name}``.
IMAGE_NAMES = ("target", "synthesised", "disparity", "automask")


@runtime_checkable
class SnippetSystem(Protocol):
    """A system that :class:`ImageLog` watches: trained on snippet batches with the stage-1 losses.

    Its networks are its ``model`` (a :class:`VOModel`) and its settings its ``config``; a protocol
    checks methods only, so the method is what marks it. :class:`~ltmvo.training.stage1.Stage1System`
    is one; stage 2's system, trained on cached features, is not.
    """

    def snippet_losses(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        """L_full's terms on a snippet batch."""
        ...


def view_images(
    target: torch.Tensor,
    sources: Sequence[torch.Tensor],
    poses: Sequence[torch.Tensor],
    disp: torch.Tensor,
    K: torch.Tensor,
    loss: LossConfig,
    *,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """The four images of one target view.

    Args:
        target: ``[1, 3, H, W]`` I_t in [0, 1].
        sources: the source frames I_s, each ``[1, 3, H, W]``; at least one.
        poses: T_{t->s} of each source, ``[1, 4, 4]``.
        disp: ``[1, 1, H, W]`` the target's sigmoid disparity (full resolution).
        K: ``[1, 3, 3]`` intrinsics of these images.
        loss: the depth range, the photometric error's ``alpha`` and ``norm``, and ``automask``.
        generator: for the auto-mask's tie-breaking noise (None: torch's global generator).

    Returns:
        ``{"target": [3, H, W], "synthesised": [3, H, W], "disparity": [1, H, W], "automask": [1, H, W]}``,
        float in [0, 1] on the CPU.
    """
    if len(sources) != len(poses) or not sources:
        raise ValueError(
            f"sources, poses: expected as many poses as sources (at least one), got {len(sources)}, {len(poses)}"
        )
    _, depth = disp_to_depth(disp, loss.min_depth, loss.max_depth)
    warped = [inverse_warp(source, depth, T, K)[0] for source, T in zip(sources, poses)]
    identity = identity_errors(target, sources, loss.alpha, loss.norm, generator=generator) if loss.automask else None
    _, automask = min_reprojection(target, warped, identity, loss.alpha, loss.norm)
    errors = torch.cat([photometric_error(w, target, loss.alpha, loss.norm) for w in warped], dim=1)  # [1, S, H, W]
    best = errors.argmin(dim=1, keepdim=True)  # [1, 1, H, W]
    synthesised = torch.stack(warped, dim=1).gather(1, best[:, :, None].expand(-1, -1, 3, -1, -1))[:, 0]
    return {
        "target": target[0].clamp(0, 1).cpu(),
        "synthesised": synthesised[0].clamp(0, 1).cpu(),
        "disparity": (disp[0] / disp.max().clamp_min(1e-12)).cpu(),
        "automask": automask[0].float().cpu(),
    }


def snippet_images(
    model: VOModel, batch: dict[str, Any], loss: LossConfig, *, generator: torch.Generator | None = None
) -> dict[str, torch.Tensor]:
    """:func:`view_images` of the middle frame of the batch's first snippet, the model run afresh.

    The model runs in eval mode under ``no_grad`` (batch norm's running statistics are left as
    they were); every submodule gets back its mode afterwards.

    Args:
        model: the networks being trained.
        batch: a snippet batch (:mod:`ltmvo.training.snippet_batch`, N >= 2).
        loss: as in :func:`view_images`.
        generator: as in :func:`view_images`.
    """
    frames, inputs, K = split_batch(batch)
    frames, inputs, K = frames[:1], inputs[:1], K[:1]
    n = frames.shape[1]
    t = n // 2
    modes = {module: module.training for module in model.modules()}
    try:
        model.eval()
        with torch.no_grad():
            outputs = model(inputs)
    finally:
        for module, training in modes.items():
            module.train(training)
    rel = outputs.poses["rel"]  # [1, N-1, 4, 4], rel[:, i] = T_{i->i+1}
    sources, poses = [frames[:, t - 1]], [se3.inverse(rel[:, t - 1])]
    if t + 1 < n:
        sources.append(frames[:, t + 1])
        poses.append(rel[:, t])
    disp = outputs.disps[0][:, t]
    with torch.no_grad():
        return view_images(frames[:, t], sources, poses, disp, K, loss, generator=generator)


class ImageLog(Callback):
    """Log :func:`snippet_images` to every TensorBoard logger every ``every`` training steps (from step 0).

    Args:
        every: training steps between two logs (positive).
        tag: the images' tag prefix.
    """

    def __init__(self, every: int, tag: str = "images") -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every: expected a positive step count, got {every!r}")
        self.every = every
        self.tag = tag

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        step = trainer.global_step
        boards = [logger for logger in trainer.loggers if isinstance(logger, TensorBoardLogger)]
        if step % self.every or not boards or not trainer.is_global_zero or not isinstance(pl_module, SnippetSystem):
            return
        generator = torch.Generator(device=batch["frames"].device).manual_seed(step)
        images = snippet_images(pl_module.model, batch, pl_module.config.loss, generator=generator)
        for board in boards:
            for name in IMAGE_NAMES:
                board.experiment.add_image(f"{self.tag}/{name}", images[name], step, dataformats="CHW")
