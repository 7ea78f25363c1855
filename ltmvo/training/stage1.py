"""Stage 1 (Zou et al., Sec. 3.3): the depth net and the pose net trained jointly with L_full.

:class:`Stage1System` is a Lightning *system* in the sense of Lightning's style guide: the networks
(a :class:`~ltmvo.nn.vo_model.VOModel`) are injected, the hyper-parameters are the experiment
config only, the objective is :func:`ltmvo.losses.objectives.full_objective`.

A batch is a snippet batch (:mod:`ltmvo.training.snippet_batch`: the frames, their augmented copies
and the intrinsics).

Every term of L_full is logged as ``"train/<term>"`` (``appearance``, ``smoothness`` and, for the
two-layer variants, ``appearance_abs`` and ``cycle``; then ``total``). The baseline and one-layer
nets predict no T^_{0->t}, so their objective has no second-layer terms.

Validation: ``validation_step`` computes the same snippet objective on a validation dataloader
when one is given (logged per epoch as ``"val/<term>"``, reduced across devices); without one,
Lightning skips it. Streaming validation on held-out sequences (ATE, KITTI relative errors) runs
the model as an agent in ``VOSequenceEnv``; ltmvo does not import the environment, so that is a
callback the ``envs`` side provides, passed to :func:`ltmvo.training.trainer.build_trainer`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytorch_lightning as pl
import torch

from ltmvo.checkpoints import LIGHTNING_STAGE_KEY, save_checkpoint
from ltmvo.config import ConfigError, ExperimentConfig
from ltmvo.losses.objectives import full_objective
from ltmvo.nn.vo_model import SnippetOutputs, VOModel
from ltmvo.training.optim import adam_with_step_decay
from ltmvo.training.snippet_batch import split_batch
from ltmvo.training.trainer import build_trainer

__all__ = ["Stage1System", "split_batch", "train_stage1"]


class Stage1System(pl.LightningModule):
    """Trains a :class:`VOModel` on N-frame snippets with L_full (paper eq. 8).

    Args:
        model: the networks; their config must equal ``config.model``.
        config: the experiment: loss settings (``config.loss``) and optimisation (``config.optim``:
            Adam, the learning rate multiplied by ``lr_drop_factor`` after ``lr_drop_epoch``
            epochs, gradient clipping by global norm when ``gradient_clip`` is set).

    Example:
        >>> from ltmvo.config import experiment_preset
        >>> config = experiment_preset("baseline", "smoke")
        >>> system = Stage1System(VOModel.from_config(config.model), config)
        >>> system.hparams["config"]["model"]["pose_net"]
        'baseline'
    """

    def __init__(self, model: VOModel, config: ExperimentConfig) -> None:
        super().__init__()
        if not isinstance(config, ExperimentConfig):
            raise ConfigError(f"config: expected an ExperimentConfig, got {type(config).__name__}")
        if model.config != config.model:
            raise ConfigError(f"model: built from {model.config}, but config.model is {config.model}")
        self.model = model
        self.config = config
        # plain builtins only, so that Lightning checkpoints load with weights_only=True
        self.save_hyperparameters({"config": config.to_dict()})

    def forward(self, inputs: torch.Tensor) -> SnippetOutputs:
        """Inference on a snippet: ``[B, N, 3, H, W]`` -> :class:`SnippetOutputs`."""
        return self.model(inputs)

    def snippet_losses(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        """L_full's terms on a snippet batch (:mod:`ltmvo.training.snippet_batch`): scalars by name,
        ``"total"`` among them (see :func:`~ltmvo.losses.objectives.full_objective`)."""
        frames, inputs, K = split_batch(batch)
        outputs = self.model(inputs)
        return full_objective(
            frames,
            outputs.disps,
            outputs.poses,
            K,
            self.config.loss,
            anchor_depth_gradient=self.config.model.second_layer_input_gradient,
        )

    def _shared_step(self, batch: dict[str, Any], stage: str) -> torch.Tensor:
        terms = self.snippet_losses(batch)
        size = batch["frames"].shape[0]
        on_step = stage == "train"
        for name, value in terms.items():
            self.log(
                f"{stage}/{name}",
                value,
                batch_size=size,
                prog_bar=name == "total",
                on_step=on_step,
                on_epoch=not on_step,
                sync_dist=not on_step,
            )
        return terms["total"]

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        return self._shared_step(batch, "train")

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        return self._shared_step(batch, "val")

    def configure_optimizers(self) -> dict[str, Any]:
        optim = self.config.optim
        return adam_with_step_decay(self.model.parameters(), optim.lr, optim.lr_drop_epoch, optim.lr_drop_factor)

    def configure_gradient_clipping(
        self,
        optimizer: torch.optim.Optimizer,
        gradient_clip_val: float | None = None,
        gradient_clip_algorithm: str | None = None,
    ) -> None:
        # the config, not the Trainer, holds the clipping value, so every trainer clips alike
        clip = self.config.optim.gradient_clip if gradient_clip_val is None else gradient_clip_val
        if clip is not None:
            self.clip_gradients(
                optimizer, gradient_clip_val=clip, gradient_clip_algorithm=gradient_clip_algorithm or "norm"
            )

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[LIGHTNING_STAGE_KEY] = 1


def train_stage1(
    model: VOModel,
    config: ExperimentConfig,
    data: pl.LightningDataModule,
    out_dir: str | os.PathLike[str],
    target: str | os.PathLike[str],
    *,
    ckpt_path: str | os.PathLike[str] | None = None,
    callbacks: Iterable[pl.Callback] = (),
    extra: dict[str, Any] | None = None,
    **trainer_kwargs: Any,
) -> Path:
    """Stage 1 of ``model`` on ``data``'s snippets; writes the ltmvo checkpoint ``target``.

    Args:
        model: the networks to train (``config.model``), already initialised (seed, ``--init``,
            pretrained PEnc): this function seeds the trainer, not the model.
        config: the experiment (``config.optim``'s schedule and seed, ``config.loss``).
        data: a datamodule of snippet batches (:mod:`ltmvo.training.snippet_batch`).
        out_dir: the Lightning run directory (checkpoints, logs; see
            :func:`~ltmvo.training.trainer.build_trainer`).
        target: the stage-1 checkpoint to write (global rank 0 writes it).
        ckpt_path: a Lightning checkpoint of this run to continue from, or None to start afresh.
        callbacks: more callbacks (streaming validation, ...).
        extra: entries recorded in the checkpoint beside the weights (e.g. where they started from).
        **trainer_kwargs: passed to :func:`~ltmvo.training.trainer.build_trainer` (accelerator,
            devices, strategy, max_steps, quiet, logger); steps per epoch default to
            ``config.optim.steps_per_epoch``.

    Returns:
        ``target`` as a :class:`~pathlib.Path`.
    """
    system = Stage1System(model, config)
    trainer_kwargs.setdefault("steps_per_epoch", config.optim.steps_per_epoch)
    trainer = build_trainer(config, out_dir, callbacks=callbacks, **trainer_kwargs)
    trainer.fit(system, datamodule=data, ckpt_path=ckpt_path, weights_only=True)
    target = Path(target)
    if trainer.is_global_zero:
        save_checkpoint(target, system.model, config, stage=1, extra=extra or {})
    return target
