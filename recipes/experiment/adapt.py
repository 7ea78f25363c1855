"""Test-time adaptation of a checkpoint to the sequence predict streams (``--adapt``).

The model is trained on the snippets of the source itself, self-supervised, with stage 1's
objective through the source's own K (:func:`ltmvo.training.adaptation.adapt`), then streamed.
What it writes, beside predict's other outputs:

    DIR/adapted/<seq>.pt       the adapted model (an ltmvo stage-1 checkpoint; ``--checkpoint`` of
                               a later run starts from it, and ``--adapt`` there adapts it further)
    DIR/adapted/<seq>/         Lightning's folder of the adaptation: ``config.yaml``, the CSV log of
                               every loss term, ``checkpoints/last.ckpt``
"""

from __future__ import annotations

import math
from pathlib import Path

from envs.snippets import SnippetDataModule
from envs.sources.base import Source
from ltmvo.config import ExperimentConfig
from ltmvo.errors import DataError
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.adaptation import AdaptationBudget, adapt
from recipes.experiment.args import TrainerOptions

__all__ = ["ADAPTED", "adapt_to_source"]

#: The top-level folder of the adapted checkpoints in predict's ``--out``.
ADAPTED = "adapted"


def adapt_to_source(
    model: VOModel,
    config: ExperimentConfig,
    source: Source,
    out: Path,
    budget: AdaptationBudget,
    trainer: TrainerOptions,
    *,
    adapted_from: Path,
) -> Path:
    """Adapt ``model`` (in place) to ``source``'s frames; returns ``out/adapted/<seq>.pt``.

    Args:
        model: the trained networks (``config.model``).
        config: the checkpoint's experiment config (losses, snippet length, batch size, augmentation).
        source: the frames to stream, at the model's working size, with their K.
        out: predict's run folder.
        budget: steps and/or minutes, and the learning rate.
        trainer: accelerator, devices, progress bar (a bar with the loss on stderr unless quiet).
        adapted_from: the checkpoint the weights came from (recorded in the adapted one).

    Raises:
        DataError: the source has fewer frames than one snippet.
    """
    length = config.data.snippet_length
    if len(source) < length:
        raise DataError(
            f"{source.name}: --adapt trains on {length}-frame snippets, but the source has {len(source)} frames "
            f"(after --stride {config.data.stride})"
        )
    # an epoch (a Lightning checkpoint) every budget.steps_per_epoch steps, however short the clip:
    # the clip's snippets repeated, and shuffled together
    batch_size = budget.batch_size or config.data.batch_size
    windows = len(source) - length + 1
    repeats = max(1, math.ceil(budget.steps_per_epoch * batch_size / windows))
    data = SnippetDataModule(
        [source] * repeats,
        snippet_length=length,
        height=config.data.height,
        width=config.data.width,
        batch_size=batch_size,
        augment=config.data.augment,
    )
    folder = out / ADAPTED
    options = {**trainer.as_kwargs(), "logger": "csv"}
    model.train()
    return adapt(
        model,
        config,
        data,
        folder / source.name,
        folder / f"{source.name}.pt",
        budget,
        extra={"adapted_from": str(adapted_from), "adapted_to": source.name},
        **options,
    )
