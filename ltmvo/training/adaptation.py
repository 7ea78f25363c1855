"""Test-time adaptation: a trained model fine-tuned, self-supervised, on the frames it will stream.

A model trained on one domain (the synthetic streets) meets another at test time (a real camera).
Li et al. (CVPR 2020, "Self-Supervised Deep Visual Odometry with Online Adaptation"; CVPR 2021,
"Generalizing to the Open World") adapt the VO network to the new domain with its own
self-supervised losses. Here the adaptation is stage 1 itself (:func:`~ltmvo.training.stage1.train_stage1`:
L_full, the same terms and weights, warps through the frames' own intrinsics K) on the snippets of
the sequence to be streamed, from the trained weights, for a budget of optimiser steps and/or wall
minutes. The learning rate is constant, and drops by the trained schedule's ``lr_drop_factor`` for
the last ``budget.final_fraction`` of the budget, of its steps or its minutes, whichever comes first
(:class:`FinalRateDrop`), as the recipes' schedules end: the steps after the drop settle the
weights that a constant rate leaves jittering between steps. Every network
trains, the second layer included (its L_{A,abs} and L_P are in L_full), so the adapted checkpoint
is a stage-1 checkpoint that streams like any other.

K enters only through the losses' warps: a wrong K gives wrong warps, so a different adapted
model and trajectory (the pose net itself reads only images).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, replace
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytorch_lightning as pl
from pytorch_lightning.callbacks import Callback, Timer

from ltmvo.config import ConfigError, ExperimentConfig
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.stage1 import train_stage1

__all__ = ["AdaptationBudget", "FinalRateDrop", "adapt", "adaptation_config"]

# Lightning needs an epoch count; a budget given in minutes alone ends on the timer long before.
_EPOCHS_WITHOUT_STEP_BUDGET = 10_000


@dataclass(frozen=True)
class AdaptationBudget:
    """How long test-time adaptation trains, and how fast.

    Attributes:
        steps: optimiser steps (batches of ``config.data.batch_size`` snippets), or None for no
            step limit.
        minutes: wall-clock minutes of training (Lightning's ``Timer``, checked after every
            step), or None for no time limit. At least one of the two is set; with both, the
            first reached ends it.
        lr: Adam's learning rate.
        final_fraction: the share of the budget (steps or minutes), at its end, trained at ``lr``
            times the trained config's ``optim.lr_drop_factor`` (0: constant throughout).
        batch_size: snippets per step; None: the trained config's ``data.batch_size``.
        steps_per_epoch: steps between two Lightning checkpoints (``last.ckpt``, which a run
            cut short continues from); at most one pass over the snippets.
    """

    steps: int | None = 600
    minutes: float | None = None
    lr: float = 1e-3
    final_fraction: float = 0.2
    batch_size: int | None = None
    steps_per_epoch: int = 50

    def __post_init__(self) -> None:
        if self.steps is None and self.minutes is None:
            raise ConfigError("adaptation budget: give steps, minutes or both")
        for name, optional in (("steps", True), ("batch_size", True), ("steps_per_epoch", False)):
            value = getattr(self, name)
            if optional and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"adaptation {name}: expected an integer >= 1, got {value!r}")
        if self.minutes is not None and not (math.isfinite(self.minutes) and self.minutes > 0):
            raise ConfigError(f"adaptation minutes: expected a positive number, got {self.minutes!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"adaptation lr: expected a positive number, got {self.lr!r}")
        if not (0 <= self.final_fraction < 1):
            raise ConfigError(f"adaptation final_fraction: expected a share in [0, 1), got {self.final_fraction!r}")


class FinalRateDrop(Callback):
    """Multiplies the learning rate by ``factor`` once, when the last ``budget.final_fraction`` of
    the budget begins: at step ``(1 - f) * steps`` or after ``(1 - f) * minutes``, whichever comes
    first. Its state (dropped or not) goes into Lightning's checkpoints, so a resumed adaptation
    does not drop twice."""

    def __init__(self, budget: AdaptationBudget, factor: float) -> None:
        self.budget, self.factor = budget, factor
        self.dropped = False
        self._start = time.monotonic()

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._start = time.monotonic()

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        if self.dropped or self.budget.final_fraction == 0:
            return
        late = 1.0 - self.budget.final_fraction
        by_steps = self.budget.steps is not None and trainer.global_step >= late * self.budget.steps
        by_time = self.budget.minutes is not None and time.monotonic() - self._start >= late * 60 * self.budget.minutes
        if by_steps or by_time:
            for optimizer in trainer.optimizers:
                for group in optimizer.param_groups:
                    group["lr"] *= self.factor
            self.dropped = True

    def state_dict(self) -> dict[str, Any]:
        return {"dropped": self.dropped}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.dropped = bool(state_dict.get("dropped", False))


def adaptation_config(config: ExperimentConfig, budget: AdaptationBudget, batches: int) -> ExperimentConfig:
    """``config`` with stage 1's schedule replaced by the budget's.

    Args:
        config: the trained model's experiment config.
        budget: steps and/or minutes, the learning rate, the batch size.
        batches: training batches in one pass over the snippets (an epoch is at most one pass).

    Returns:
        the config with a constant ``budget.lr`` (:class:`FinalRateDrop` drops it), epochs of
        ``min(budget.steps_per_epoch, batches)`` steps, as many as the step budget needs, and the
        budget's batch size. The losses, the networks and the other data settings stay the trained
        model's, so the adapted model is scored and streamed exactly as the trained one is.
    """
    per_epoch = max(1, min(budget.steps_per_epoch, batches))
    epochs = _EPOCHS_WITHOUT_STEP_BUDGET if budget.steps is None else max(1, math.ceil(budget.steps / per_epoch))
    optim = replace(config.optim, lr=budget.lr, lr_drop_epoch=None, epochs=epochs, steps_per_epoch=per_epoch)
    data = replace(config.data, batch_size=budget.batch_size or config.data.batch_size)
    return replace(config, optim=optim, data=data)


def adapt(
    model: VOModel,
    config: ExperimentConfig,
    data: pl.LightningDataModule,
    out_dir: str | os.PathLike[str],
    target: str | os.PathLike[str],
    budget: AdaptationBudget,
    *,
    ckpt_path: str | os.PathLike[str] | None = None,
    extra: dict[str, Any] | None = None,
    **trainer_kwargs: Any,
) -> Path:
    """Fine-tune ``model`` in place with stage 1's objective on ``data`` within ``budget``.

    Args:
        model: the trained networks (``config.model``); trained in place.
        config: the trained model's experiment config (losses, networks, data settings).
        data: a datamodule of snippets of the sequence to adapt to (``envs.snippets.SnippetDataModule``
            over its source, of ``budget.batch_size`` snippets a batch: ``frames`` ``[B, N, 3, H, W]``,
            ``K`` ``[B, 3, 3]`` in pixels of those frames).
        out_dir: the Lightning run folder (``checkpoints/last.ckpt``, CSV logs of every term).
        target: the adapted ltmvo checkpoint to write (stage 1, with ``extra`` recorded).
        budget: the steps and/or minutes, and the learning rate.
        ckpt_path: a ``last.ckpt`` of an adaptation cut short, to continue it.
        extra: entries recorded in the checkpoint beside the weights (e.g. what was adapted from).
        **trainer_kwargs: passed on to :func:`~ltmvo.training.trainer.build_trainer` (accelerator,
            devices, quiet, logger).

    Returns:
        ``target`` as a :class:`~pathlib.Path`.
    """
    data.setup("fit")
    adapted = adaptation_config(config, budget, len(data.train_dataloader()))
    callbacks: list[Callback] = [FinalRateDrop(budget, config.optim.lr_drop_factor)]
    if budget.minutes is not None:
        callbacks.append(Timer(duration=timedelta(minutes=budget.minutes), interval="step"))
    record = {"adaptation": dataclasses.asdict(budget), **(extra or {})}
    return train_stage1(
        model,
        adapted,
        data,
        out_dir,
        target,
        ckpt_path=ckpt_path,
        callbacks=callbacks,
        extra=record,
        max_steps=-1 if budget.steps is None else budget.steps,
        **trainer_kwargs,
    )
