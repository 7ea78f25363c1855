"""One way to build a Lightning ``Trainer`` for ltmvo's systems (stage 1, stage 2, recipes).

A run directory ``out_dir`` gets:

- ``config.yaml``: the :class:`~ltmvo.config.ExperimentConfig` of the run;
- ``checkpoints/``: Lightning checkpoints after every epoch and ``last.ckpt``, each written
  atomically; ``last.ckpt`` is overwritten, never versioned (``last-v1.ckpt``), so it is always this
  run's newest (:func:`last_checkpoint`). Resume an interrupted run with ``trainer.fit(system, ...,
  ckpt_path=last_checkpoint(out_dir), weights_only=True)`` (ltmvo's systems keep their
  hyper-parameters plain, so this loads safely); :func:`ltmvo.checkpoints.load_model` reads
  the same files;
- ``logs/version_<k>/metrics.csv`` (and ``hparams.yaml``): every logged term, written atomically; a
  resumed run continues its version without the rows past the checkpoint
  (:mod:`ltmvo.training.run_log`);
- with ``logger="tensorboard"``, also ``tensorboard/version_<k>/``: TensorBoard event files of the
  same terms, the learning rate of each step (Lightning's ``LearningRateMonitor``: ``lr-Adam``),
  the configuration as hyper-parameters (the HPARAMS tab, :class:`TensorBoardHparams`, against the
  streaming validation's ``val/*`` scores) and, for stage 1, every ``log_images_every`` steps the
  images of :class:`~ltmvo.training.image_log.ImageLog` (``tensorboard --logdir out_dir/tensorboard``). The
  CSV log is kept beside it: it is what a resumed run continues and what ``losses.png`` plots (a
  resumed run's TensorBoard events go to a new version, which TensorBoard shows beside the first).

Progress: unless ``quiet``, Lightning's bar goes to stderr
(:class:`~ltmvo.training.progress.StderrProgressBar`), so a script's stdout holds only what it prints.

Seeding: :func:`build_trainer` calls ``pl.seed_everything(config.optim.seed, workers=True)``, so
call it before building the model to make the initialisation reproducible, and
:class:`ReseedEachStep` seeds Python, NumPy and torch again before every training step from (seed,
rank, global step). Random draws inside a step (auto-masking's tie-breaking noise) then depend only
on those, not on what ran before (Lightning checkpoints do not store the generators' state). Data
order and augmentation must not draw from the global generators either: Lightning creates a resumed
run's first iterator, and fetches its first batch, at another point than an uninterrupted run. They
are seeded from the seed, the epoch (which Lightning passes to the sampler's ``set_epoch``) and the
item, as ``envs.snippets.SeededSampler`` does. Then, on the CPU, a run resumed from
:func:`last_checkpoint` ends bit-identical to an uninterrupted one, weights and logged losses alike.
Checkpoints are taken at the end of each epoch, so a killed run resumes from an epoch boundary;
``max_steps`` inside an epoch ends that epoch for Lightning (a run resumed from there starts the
next epoch), so stop at a multiple of ``steps_per_epoch`` to continue later. On GPUs, bilinear
sampling's backward uses atomic additions, so runs agree only to rounding.

Multi-device: ``accelerator``, ``devices``, ``strategy`` and ``num_nodes`` go to Lightning as they
are (e.g. ``devices=2, strategy="ddp"``; on CPUs DDP uses the gloo backend). On several machines
each one starts its ``devices`` processes itself (torchrun, or SLURM's srun; Lightning reads their
environment), and the global rank runs over every process of every machine. ``"ddp"`` launches the calling
script again once per extra device, so call this from a script guarded by
``if __name__ == "__main__":``; ``"ddp_spawn"`` runs from anywhere but pickles the system and the
dataloaders.

Quiet: :func:`build_trainer` drops four messages of Lightning's that say nothing about the run
(:func:`quiet_lightning`): the tip that advertises its cloud logger, the ``LeafSpec`` deprecation
warning that its own tree utilities trigger in torch, the warning that a validation dataloader is
empty (ltmvo's datamodules return none when there is no validation set; the streaming validation
runs as a callback), and the warning that modules are in eval mode when training starts (stage 2
keeps the networks it does not train frozen, in eval mode).
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import random
import re
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import Callback, ModelCheckpoint
from pytorch_lightning.loggers import Logger
from pytorch_lightning.plugins.io import TorchCheckpointIO
from pytorch_lightning.utilities.rank_zero import rank_zero_only

from ltmvo.config import ExperimentConfig, save_config
from ltmvo.files import atomic_write
from ltmvo.training.image_log import ImageLog
from ltmvo.training.progress import StderrProgressBar
from ltmvo.training.run_log import ContinueLog, RunLog

__all__ = [
    "LOGGERS",
    "LOG_IMAGES_EVERY",
    "AtomicCheckpointIO",
    "HPARAMS_METRICS",
    "ReseedEachStep",
    "TensorBoardHparams",
    "build_trainer",
    "checkpoint_dir",
    "last_checkpoint",
    "quiet_lightning",
]

#: The loggers :func:`build_trainer` builds by name (the recipes' ``--logger``).
LOGGERS = ("csv", "tensorboard")
#: Training steps between two image logs of the TensorBoard logger (the recipes' ``--log-images-every``).
LOG_IMAGES_EVERY = 100

_EPOCH_CHECKPOINT = re.compile(r"^epoch=(\d+)-step=(\d+)\.ckpt$")


class ReseedEachStep(Callback):
    """Seed Python, NumPy and torch from (seed, rank, global step) before every training step.

    What lets a resumed run repeat an uninterrupted one: the generators' state in a step no longer
    depends on what ran before it.

    Args:
        seed: the run's seed (``config.optim.seed``).
    """

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def on_train_batch_start(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        key = f"{self.seed}:{trainer.global_rank}:{trainer.global_step}".encode()
        value = int.from_bytes(hashlib.sha256(key).digest()[:8], "little")
        random.seed(value)
        np.random.seed(value % 2**32)
        torch.manual_seed(value)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint files written through :func:`ltmvo.files.atomic_write`.

    A kill while ``last.ckpt`` is written leaves the previous ``last.ckpt``, never a truncated one.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"storage_options: not supported by {type(self).__name__}, got {storage_options!r}")
        atomic_write(path, lambda handle: torch.save(checkpoint, handle))


def checkpoint_dir(out_dir: str | os.PathLike[str]) -> Path:
    """Where :func:`build_trainer`'s ``ModelCheckpoint`` writes: ``out_dir / "checkpoints"``."""
    return Path(out_dir) / "checkpoints"


def last_checkpoint(out_dir: str | os.PathLike[str]) -> Path | None:
    """The run's newest checkpoint, the file to resume from; None if it has none.

    ``out_dir/checkpoints/last.ckpt`` (which :func:`build_trainer`'s callback overwrites after every
    epoch), else the epoch checkpoint ``epoch=E-step=S.ckpt`` of the largest step. Versioned copies
    such as ``last-v1.ckpt`` are not this run's and are never returned.
    """
    folder = checkpoint_dir(out_dir)
    last = folder / "last.ckpt"
    if last.is_file():
        return last
    steps = {}
    if folder.is_dir():
        for path in folder.iterdir():
            match = _EPOCH_CHECKPOINT.match(path.name)
            if match and path.is_file():
                steps[path] = (int(match[2]), int(match[1]))
    return max(steps, key=steps.__getitem__) if steps else None


#: Lightning's loggers of rank-zero messages (pytorch_lightning's and, under it, lightning_fabric's)
_RANK_ZERO_LOGGERS = ("pytorch_lightning.utilities.rank_zero", "lightning_fabric.utilities.rank_zero")
#: (message regex, the module the warning is attributed to) of the warnings :func:`quiet_lightning` drops
_LIGHTNING_WARNINGS = (
    (r"`isinstance\(treespec, LeafSpec\)` is deprecated", r"pytorch_lightning\.utilities\._pytree"),
    (r"Total length of `(list|tuple)` across ranks is zero", r"pytorch_lightning\."),
    (r"Found \d+ module\(s\) in eval mode at the start of training", r"pytorch_lightning\.loops\."),
)


class _DropTips(logging.Filter):
    """Drops Lightning's advertising tips (``"💡 Tip: ..."``), keeps every other record."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("💡 Tip:")


def quiet_lightning() -> None:
    """Drop Lightning's tip and its three warnings that say nothing about the run (see the module's
    docstring); every other message, and these messages from any other module, still shows."""
    for name in _RANK_ZERO_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropTips) for f in logger.filters):
            logger.addFilter(_DropTips())
    for message, module in _LIGHTNING_WARNINGS:
        warnings.filterwarnings("ignore", message=message, module=module)


def build_trainer(
    config: ExperimentConfig,
    out_dir: str | os.PathLike[str],
    *,
    accelerator: str = "cpu",
    devices: int | str | Sequence[int] = 1,
    strategy: str | Any = "auto",
    num_nodes: int = 1,
    max_epochs: int | None = None,
    max_steps: int = -1,
    steps_per_epoch: int | None = None,
    callbacks: Iterable[Callback] = (),
    quiet: bool = False,
    logger: bool | str | Logger | Iterable[Logger] = True,
    log_images_every: int = LOG_IMAGES_EVERY,
) -> pl.Trainer:
    """A seeded ``Trainer`` that checkpoints and logs into ``out_dir``.

    Args:
        config: the experiment (its seed; it is also written to ``out_dir/config.yaml``).
        out_dir: the run directory.
        accelerator: Lightning's accelerator (``"cpu"``, ``"gpu"``, ``"auto"``).
        devices: how many (or which) devices.
        strategy: Lightning's strategy (``"auto"``, ``"ddp"``, ``"ddp_spawn"``, ...).
        num_nodes: machines of the run, each running ``devices`` processes (Lightning's
            ``num_nodes``; the launcher on each machine, torchrun or SLURM's srun, starts them).
        max_epochs: epochs to train; None: ``config.optim.epochs`` (stage 2 passes its own).
        max_steps: stop after this many optimiser steps (-1: no limit).
        steps_per_epoch: training batches per epoch (None: the whole loader; stage 1 passes
            ``config.optim.steps_per_epoch``, stage 2 ``config.stage2.steps_per_epoch``).
        callbacks: more callbacks (streaming validation, ...), after the checkpointing one.
        quiet: no progress bar and no model summary (tests, CI); otherwise the bar is on stderr.
        logger: True or ``"csv"``: a :class:`~ltmvo.training.run_log.RunLog` (CSV) into
            ``out_dir/logs``; ``"tensorboard"``: that and a ``TensorBoardLogger`` into
            ``out_dir/tensorboard``, with an :class:`~ltmvo.training.image_log.ImageLog`; False:
            none; or Lightning loggers.
        log_images_every: with ``"tensorboard"``, training steps between two image logs (0: none).

    Returns:
        the ``Trainer``; ``trainer.checkpoint_callback.dirpath`` is ``out_dir/checkpoints``.
    """
    quiet_lightning()
    out_dir = Path(out_dir)
    logger, more = _loggers(logger, out_dir, log_images_every)  # a bad name fails before anything is written
    pl.seed_everything(config.optim.seed, workers=True, verbose=False)
    if rank_zero_only.rank == 0:  # DDP relaunches this script once per device: write once
        save_config(out_dir / "config.yaml", config)
    # one run per folder: overwrite last.ckpt rather than write last-v1.ckpt beside another run's
    checkpointing = ModelCheckpoint(
        dirpath=checkpoint_dir(out_dir), filename="{epoch}-{step}", save_last=True, enable_version_counter=False
    )
    all_callbacks: list[Callback] = [checkpointing, ReseedEachStep(config.optim.seed), ContinueLog(), *callbacks]
    if not quiet:
        all_callbacks.append(StderrProgressBar())
    all_callbacks += more
    return pl.Trainer(
        accelerator=accelerator,
        devices=devices,
        strategy=strategy,
        num_nodes=num_nodes,
        max_epochs=config.optim.epochs if max_epochs is None else max_epochs,
        max_steps=max_steps,
        limit_train_batches=1.0 if steps_per_epoch is None else steps_per_epoch,
        callbacks=all_callbacks,
        logger=logger,
        plugins=[AtomicCheckpointIO()],
        default_root_dir=out_dir,
        enable_progress_bar=not quiet,
        enable_model_summary=not quiet,
        num_sanity_val_steps=0,
        log_every_n_steps=1,
    )


#: the scores that TensorBoard's HPARAMS tab shows beside the hyper-parameters (streaming validation's)
HPARAMS_METRICS = ("val/ate_m", "val/t_rel_percent", "val/r_rel_deg_per_m", "val/snippet_ate")


def _flat_hparams(tree: dict[str, Any], prefix: str = "") -> dict[str, bool | int | float | str]:
    """A nested config dict as TensorBoard's hyper-parameters: dotted keys, scalar values (None and
    sequences as text)."""
    flat: dict[str, bool | int | float | str] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flat_hparams(value, f"{name}."))
        else:
            flat[name] = value if isinstance(value, bool | int | float | str) else str(value)
    return flat


class TensorBoardHparams(Callback):
    """The run's configuration in TensorBoard's HPARAMS tab, with :data:`HPARAMS_METRICS` as its scores.

    Lightning's ``TensorBoardLogger`` writes the hyper-parameters to ``hparams.yaml`` only when no
    metric is named (``default_hp_metric=False``); this writes the plugin's summaries once at the start
    of fitting, naming the scores without logging a value for them (their values are the scalars of
    the same names, as the streaming validation logs them).
    """

    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        from pytorch_lightning.loggers import TensorBoardLogger
        from torch.utils.tensorboard.summary import hparams

        config = pl_module.hparams.get("config") if isinstance(pl_module.hparams, dict) else None
        if not trainer.is_global_zero or not isinstance(config, dict):
            return
        params = {
            **_flat_hparams(config),
            "trainer.world_size": trainer.world_size,
            "trainer.num_nodes": trainer.num_nodes,
        }
        summaries = hparams(params, dict.fromkeys(HPARAMS_METRICS, 0.0))
        for logger in trainer.loggers:
            if isinstance(logger, TensorBoardLogger):
                writer = logger.experiment._get_file_writer()
                for summary in summaries:
                    writer.add_summary(summary)


def _loggers(
    logger: bool | str | Logger | Iterable[Logger], out_dir: Path, log_images_every: int
) -> tuple[bool | Logger | Iterable[Logger], list[Callback]]:
    """The loggers :func:`build_trainer` names by ``logger``, and the callbacks they come with."""
    if isinstance(log_images_every, bool) or not isinstance(log_images_every, int) or log_images_every < 0:
        raise ValueError(f"log_images_every: expected a step count >= 0, got {log_images_every!r}")
    if logger is True or logger == "csv":
        return RunLog(out_dir, name="logs"), []
    if logger == "tensorboard":
        if importlib.util.find_spec("tensorboard") is None and importlib.util.find_spec("tensorboardX") is None:
            raise ModuleNotFoundError(
                "logger 'tensorboard': needs the tensorboard package (pip install 'ltmvo[tensorboard]')"
            )
        from pytorch_lightning.callbacks import LearningRateMonitor
        from pytorch_lightning.loggers import TensorBoardLogger

        loggers = [
            RunLog(out_dir, name="logs"),
            TensorBoardLogger(out_dir, name="tensorboard", default_hp_metric=False),
        ]
        callbacks: list[Callback] = [LearningRateMonitor(logging_interval="step"), TensorBoardHparams()]
        return loggers, callbacks + ([ImageLog(log_images_every)] if log_images_every else [])
    if isinstance(logger, str):
        raise ValueError(f"logger: expected one of {', '.join(LOGGERS)}, got {logger!r}")
    return logger, []
