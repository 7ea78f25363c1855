"""Validation by streaming: a Lightning callback that runs the model being trained as a VO agent.

Every ``every_n_epochs`` epochs the callback wraps the LightningModule's ``model`` (a
:class:`~ltmvo.nn.vo_model.VOModel`) in a :class:`~ltmvo.agent.StreamingVO`, streams it through
``VOSequenceEnv`` over each held-out source (:func:`envs.evaluate.evaluate_agent`) and logs the
trajectory metrics per sequence and their mean over the sequences:

- ``{prefix}/ate_m``: ATE RMSE after Sim(3) alignment, metres (in the ground truth's unit);
- ``{prefix}/t_rel_percent``, ``{prefix}/r_rel_deg_per_m``: KITTI relative errors (after Sim(3))
  over segments of ``lengths`` metres;
- ``{prefix}/snippet_ate``: the 5-frame snippet ATE;

the score keys of :func:`ltmvo.evaluation.score_trajectory` (as in ``metrics.json``), with
``/{source name}`` appended for the per-sequence values. Only finite values are logged: the KITTI
errors have no segment on a path shorter than the shortest length (then nothing is logged for
them, and the mean runs over the sequences that have one). The default lengths, ``"auto"``, are
the benchmark's 100..800 m on paths longer than 100 m and 10..80 % of the path on shorter ones,
whose numbers are then not the KITTI figures.

The model runs in eval mode under ``torch.inference_mode`` on the module's device; afterwards every
submodule gets back the train/eval mode it had (a frozen, eval-mode part stays in eval mode). Under
DDP the global-zero rank evaluates and broadcasts the numbers, so every rank logs the same values.

Into TensorBoard loggers (the recipes' ``--logger tensorboard``) the global-zero rank also logs each
sequence's top-down trajectory, the Sim(3)-aligned estimate over the ground truth, as the image
``{prefix}/trajectory/{source name}`` at the evaluation's step: stage 1 and stage 2 alike.

While it runs, one bar over the frames of all sources (frames/s, on stderr) shows its progress;
by default it follows the trainer: none when the trainer has no progress bar (``quiet``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import pytorch_lightning as pl

from envs.evaluate import episode_frames, evaluate_agent, frame_bar
from envs.sources.base import Source
from ltmvo.agent import StreamingVO
from ltmvo.config import ExperimentConfig, config_from_dict
from ltmvo.evaluation.scoring import Lengths
from ltmvo.nn.vo_model import VOModel

__all__ = ["StreamingValidation", "METRIC_KEYS"]

#: The scores (keys of :func:`ltmvo.evaluation.score_trajectory`) logged per sequence and averaged.
METRIC_KEYS: tuple[str, ...] = ("ate_m", "t_rel_percent", "r_rel_deg_per_m", "snippet_ate")


class StreamingValidation(pl.Callback):
    """Log streaming-VO metrics of ``pl_module.model`` on held-out sources at the end of epochs.

    Args:
        sources: the held-out sequences (with ground truth; names must differ).
        every_n_epochs: evaluate after epochs k - 1, 2k - 1, ... (0-based), i.e. every k-th epoch.
        on: ``"validation"`` (end of the validation epoch; skipped in the sanity check) or
            ``"train"`` (end of the training epoch, for runs without a validation loop).
        snippet_length: N of the agent's two-layer window; None: the module's config, else 7.
        image_size: the model's input ``(height, width)``; None: the module's config, else each
            source's own size.
        length: frames per sequence from its start (None: all).
        lengths: KITTI segment lengths (m) or ``"auto"``, see the module docstring.
        step: frames between segment starts.
        prefix: metric name prefix.
        progress: show a bar over the frames while evaluating; None: when the trainer shows its
            progress bar.

    The module's experiment config is taken from a ``config`` attribute holding an
    :class:`~ltmvo.config.ExperimentConfig`, or from ``hparams["config"]`` (its ``to_dict()``).

    Attributes:
        results: after an evaluation, source name -> its metrics (as
            :func:`envs.evaluate.evaluate_agent` returns them: the scores of
            :func:`ltmvo.evaluation.score_trajectory`, NaN included, and ``"mean_reward"``).
        trajectories: on the rank that evaluated, source name -> (estimate, ground truth) poses.
    """

    def __init__(
        self,
        sources: Sequence[Source],
        *,
        every_n_epochs: int = 1,
        on: Literal["validation", "train"] = "validation",
        snippet_length: int | None = None,
        image_size: tuple[int, int] | None = None,
        length: int | None = None,
        lengths: Lengths = "auto",
        step: int = 10,
        prefix: str = "val",
        progress: bool | None = None,
    ) -> None:
        super().__init__()
        sources = list(sources)
        if not sources:
            raise ValueError("sources: expected at least one held-out source")
        for i, source in enumerate(sources):
            if not isinstance(source, Source):
                raise TypeError(f"sources[{i}]: expected an envs.sources.Source, got {type(source).__name__}")
            if not source.has_ground_truth:
                raise ValueError(f"sources[{i}] ({source.name}): has no ground truth to validate against")
        names = [s.name for s in sources]
        if len(set(names)) != len(names):
            raise ValueError(f"sources: names must differ (they name the logged metrics), got {names}")
        if isinstance(every_n_epochs, bool) or not isinstance(every_n_epochs, int) or every_n_epochs < 1:
            raise ValueError(f"every_n_epochs: expected a positive integer, got {every_n_epochs!r}")
        if on not in ("validation", "train"):
            raise ValueError(f"on: expected 'validation' or 'train', got {on!r}")
        self.sources = sources
        self.every_n_epochs = every_n_epochs
        self.on = on
        self.snippet_length = snippet_length
        self.image_size = image_size
        self.length = length
        self.lengths = lengths if lengths is None or isinstance(lengths, str) else tuple(lengths)
        self.step = step
        self.prefix = prefix
        self.progress = progress
        self.results: dict[str, dict[str, Any]] = {}
        self.trajectories: dict[str, tuple[Any, Any]] = {}

    # -- Lightning hooks ----------------------------------------------------------------------------

    def on_validation_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.on == "validation" and not trainer.sanity_checking and self._due(trainer):
            self.evaluate(trainer, pl_module)

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.on == "train" and self._due(trainer):
            self.evaluate(trainer, pl_module)

    # -- the work -----------------------------------------------------------------------------------

    def evaluate(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> dict[str, float]:
        """Evaluate now and log; returns the logged name -> value (finite values only)."""
        show = trainer.progress_bar_callback is not None if self.progress is None else self.progress
        results = self.run_sequences(pl_module, progress=show) if trainer.is_global_zero else None
        results = trainer.strategy.broadcast(results, src=0)
        self.results = results
        logged = self.summarise(results)
        for name, value in logged.items():
            pl_module.log(name, value, on_step=False, on_epoch=True)
        if trainer.is_global_zero:
            self._log_trajectories(trainer)
        return logged

    def _log_trajectories(self, trainer: pl.Trainer) -> None:
        """Each sequence's aligned trajectory as a TensorBoard image (only into TensorBoard loggers)."""
        from pytorch_lightning.loggers import TensorBoardLogger

        boards = [logger for logger in trainer.loggers if isinstance(logger, TensorBoardLogger)]
        if not boards:
            return
        from ltmvo.evaluation.metrics import align_trajectory
        from ltmvo.evaluation.plots import trajectory_image

        for name, (estimate, gt) in self.trajectories.items():
            aligned = align_trajectory(gt, estimate, align="sim3")[0]
            image = trajectory_image(gt, {"estimate (Sim(3))": aligned}, title=f"{name}, step {trainer.global_step}")
            for board in boards:
                board.experiment.add_image(
                    f"{self.prefix}/trajectory/{name}", image, trainer.global_step, dataformats="HWC"
                )

    def run_sequences(self, pl_module: pl.LightningModule, *, progress: bool = False) -> dict[str, dict[str, float]]:
        """Stream the module's model over every source; source name -> metrics. Restores the modes.

        ``progress``: one bar over the frames of all sources, on stderr.
        """
        model = getattr(pl_module, "model", None)
        if not isinstance(model, VOModel):
            got = type(model).__name__
            raise TypeError(f"StreamingValidation: expected the LightningModule's 'model' to be a VOModel, got {got}")
        config = _experiment_config(pl_module)
        snippet_length = self.snippet_length or (config.data.snippet_length if config else 7)
        image_size = self.image_size or ((config.data.height, config.data.width) if config else None)
        modes = {module: module.training for module in model.modules()}
        total = sum(episode_frames(source, length=self.length) for source in self.sources)
        # below the training bar, and gone when done: the epoch's line stays the training bar's
        bar = frame_bar(total, f"{self.prefix}: streaming", disable=not progress, leave=False)
        try:
            agent = StreamingVO(model, snippet_length=snippet_length, image_size=image_size, device=None)
            results = {}
            for source in self.sources:
                bar.set_postfix_str(source.name, refresh=False)
                estimate, gt, metrics = evaluate_agent(
                    agent, source, length=self.length, lengths=self.lengths, step=self.step, on_frame=bar.update
                )
                results[source.name] = metrics
                self.trajectories[source.name] = (estimate, gt)
        finally:
            bar.close()
            for module, training in modes.items():
                module.train(training)
        return results

    def summarise(self, results: dict[str, dict[str, float]]) -> dict[str, float]:
        """Name -> value to log: each finite per-sequence metric and the mean of each over sequences."""
        logged: dict[str, float] = {}
        for key in METRIC_KEYS:
            values = []
            for name, metrics in results.items():
                value = metrics.get(key, math.nan)
                if math.isfinite(value):
                    logged[f"{self.prefix}/{key}/{name}"] = float(value)
                    values.append(float(value))
            if values:
                logged[f"{self.prefix}/{key}"] = sum(values) / len(values)
        return logged

    def _due(self, trainer: pl.Trainer) -> bool:
        return (trainer.current_epoch + 1) % self.every_n_epochs == 0


def _experiment_config(pl_module: pl.LightningModule) -> ExperimentConfig | None:
    config: Any = getattr(pl_module, "config", None)
    if isinstance(config, ExperimentConfig):
        return config
    hparams = getattr(pl_module, "hparams", None)
    if hparams is not None and isinstance(hparams.get("config"), dict):
        return config_from_dict(hparams["config"])
    return None
