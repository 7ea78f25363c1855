"""The steps a recipe chains: stage 1, the stage-2 feature cache, stage 2, evaluation.

Each step takes the configuration and explicit parameters (never the command line), reads its
inputs from, and writes its outputs into, the run folder, so a recipe is a short sequence of calls
and an interrupted run continues (``--resume``) where it stopped. Errors are
:class:`~ltmvo.errors.LtmvoError` subclasses, which the recipes' ``main`` prints as one line:

    DIR/config.yaml                       the experiment
    DIR/stage1/  checkpoints/ logs/        Lightning checkpoints (last.ckpt) and CSV logs
    DIR/stage1.pt                         the stage-1 model (ltmvo checkpoint, weights only)
    DIR/cache/                            the stage-2 feature cache of the training sequences
    DIR/stage2/ ... DIR/stage2.pt         stage 2 likewise
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from tqdm import tqdm

from envs.evaluate import frame_bar
from envs.sources.base import Source
from envs.validation import StreamingValidation
from ltmvo.checkpoints import CheckpointError, load_checkpoint, load_model, state_dict_hash
from ltmvo.config import PROCEDURAL_INIT, ExperimentConfig
from ltmvo.errors import LtmvoError
from ltmvo.nn.vo_model import VOModel
from ltmvo.pretraining.checkpoint import load_pose_init
from ltmvo.pretraining.depth_checkpoint import load_depth_init
from ltmvo.pretraining.depth_train import resolve_depth_init
from ltmvo.pretraining.train import resolve_pose_init
from ltmvo.training.feature_cache import CacheSequence, extract
from ltmvo.training.stage1 import train_stage1
from ltmvo.training.stage2 import train_stage2
from ltmvo.training.trainer import last_checkpoint
from recipes.experiment.args import TrainerOptions
from recipes.experiment.data import ExperimentData
from recipes.experiment.distributed import is_global_zero, rank_and_world_size, wait_for_all_ranks
from recipes.experiment.report import evaluate_geometric, evaluate_model, plot_losses, write_report
from recipes.experiment.run_folder import RunFolder, closing_summary, record_config, staged_outputs

VALIDATION_FRAMES = 300
# Segment lengths of the validation's relative errors over those frames (not the KITTI figures).
VALIDATION_LENGTHS = tuple(25.0 * k for k in range(1, 9))
# Frames per feature-cache chunk (extract's default), which the cache's progress bar counts by.
CACHE_CHUNK = 60

__all__ = [
    "SourceFrames",
    "initial_model",
    "starting_model",
    "check_starting_weights",
    "StartingWeightsError",
    "validation_sources",
    "run_stage1",
    "run_feature_cache",
    "run_stage2",
    "run_method",
    "evaluate_and_report",
    "write_evaluation",
]

T = TypeVar("T")


def say(message: str) -> None:
    """What the run tells its user (rank 0 only, on stderr beside the progress bars)."""
    if is_global_zero():
        print(message, file=sys.stderr, flush=True)


class SourceFrames:
    """A source's images as the cache reads them: ``[H, W, 3]`` uint8 at the working size."""

    def __init__(self, source: Source) -> None:
        self.source = source

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.source.image(index)


def initial_model(path: Path, config: ExperimentConfig) -> VOModel:
    """The model of checkpoint ``path`` to start stage 1 from (``--init``).

    Raises:
        CheckpointError: the file is not an ltmvo checkpoint, or its networks are not ``config.model``
            (``pose_init`` and ``depth_init``, where each started, do not count).
    """
    model, saved = load_model(path)
    if replace(saved.model, pose_init=None, depth_init=None) != replace(config.model, pose_init=None, depth_init=None):
        theirs, ours = asdict(saved.model), asdict(config.model)
        differ = sorted(k for k in ours if theirs.get(k) != ours[k] and k not in ("pose_init", "depth_init"))
        raise CheckpointError(
            f"{path}: --init needs the same networks as this run; these model settings differ: "
            + ", ".join(f"{k} ({theirs.get(k)!r} there, {ours[k]!r} here)" for k in differ)
        )
    return model.train()


class StartingWeightsError(LtmvoError):
    """A weight file that starts the run (``--init``, ``--pose-init``, ``--depth-init``) cannot be used."""


def _named(flag: str, load: Callable[..., T], *args: Any) -> T:
    """``load(*args)``, with an error that names ``flag`` before the file."""
    try:
        return load(*args)
    except LtmvoError as error:
        raise StartingWeightsError(f"{flag}: {error}") from None


def _load_starting_weights(model: VOModel, pose_init: str | None, depth_init: str | None) -> None:
    """PEnc from the FlowNet-S file ``pose_init``, the depth net from the file ``depth_init``, each where given."""
    if pose_init is not None:
        _named("--pose-init (model.pose_init)", load_pose_init, model, pose_init)
    if depth_init is not None:
        _named("--depth-init (model.depth_init)", load_depth_init, model, depth_init)


def starting_model(config: ExperimentConfig, *, init: Path | None = None, quiet: bool = False) -> VOModel:
    """The model stage 1 starts from, seeded by ``config.optim.seed``.

    ``init`` (an ltmvo checkpoint) gives every weight; otherwise the networks start fresh, with PEnc
    from ``config.model.pose_init`` and the depth net from ``config.model.depth_init``
    (``"procedural"``: the built-in pretrainings, trained on first use and cached,
    :func:`ltmvo.pretraining.resolve_pose_init` and :func:`ltmvo.pretraining.resolve_depth_init`;
    a torchvision ResNet file starts DEnc alone). ``quiet``: no progress bar for a pretraining that
    runs.
    """
    torch.manual_seed(config.optim.seed)
    if init is not None:
        return _named("--init", initial_model, init, config)
    model = VOModel.from_config(config.model)
    height, width = config.data.height, config.data.width
    pose_init = resolve_pose_init(config.model, height, width, progress=not quiet)
    depth_init = resolve_depth_init(config.model, height, width, progress=not quiet)
    _load_starting_weights(model, pose_init, depth_init)
    return model


def check_starting_weights(config: ExperimentConfig, *, init: Path | None) -> None:
    """Load every weight file the run starts from into a model that is then dropped, so that a bad
    one (a crafted pickle, another width) is refused before the run folder is made.

    Raises:
        StartingWeightsError: the file cannot start the run (its flag and the reason named).
    """
    if init is not None:
        _named("--init", initial_model, init, config)
        return
    files = [None if value == PROCEDURAL_INIT else value for value in (config.model.pose_init, config.model.depth_init)]
    if any(file is not None for file in files):
        _load_starting_weights(VOModel.from_config(config.model), *files)


def validation_sources(validation: Sequence[Source]) -> list[Source]:
    """The first ``VALIDATION_FRAMES`` frames of each held-out sequence that has ground truth.

    Streaming validation scores trajectories, so a source without ground truth (a video) is left
    out, and the run says so.
    """
    scored = [source for source in validation if source.has_ground_truth]
    skipped = [source.name for source in validation if not source.has_ground_truth]
    if skipped:
        say(f"streaming validation skipped for {', '.join(skipped)}: no ground truth to score against")
    # bounded per epoch; the final evaluation runs the whole sequences
    return [source[:VALIDATION_FRAMES] for source in scored]


def run_stage1(
    config: ExperimentConfig,
    train: Sequence[Source],
    validation: Sequence[Source],
    out: Path,
    trainer: TrainerOptions,
    *,
    resume: bool = False,
    init: Path | None = None,
) -> Path:
    """Stage 1: depth and pose nets trained jointly with L_full on N-frame snippets.

    The model starts from :func:`starting_model` (``init``, ``config.model.pose_init``,
    ``config.model.depth_init``). Validation runs the model as a streaming agent through ``VOSequenceEnv`` on
    ``validation`` after every epoch. With ``resume`` a finished stage is kept and an interrupted
    one continues from its newest checkpoint. Returns the path of ``DIR/stage1.pt``.
    """
    from envs.snippets import SnippetDataModule

    target = out / "stage1.pt"
    if target.exists() and resume:
        say(f"stage 1: kept {target} (finished earlier)")
        return target
    data = SnippetDataModule(
        train,
        snippet_length=config.data.snippet_length,
        height=config.data.height,
        width=config.data.width,
        batch_size=config.data.batch_size,
        num_workers=config.data.num_workers,
        augment=config.data.augment,
    )
    model = starting_model(config, init=init, quiet=trainer.quiet)
    heads = validation_sources(validation)
    callbacks = [StreamingValidation(heads, on="train", prefix="val", lengths=VALIDATION_LENGTHS)] if heads else []
    resume_from = last_checkpoint(out / "stage1") if resume else None
    if resume_from is not None:
        say(f"stage 1: resuming from {resume_from}")
    extra = {} if init is None else {"initialised_from": str(init)}
    train_stage1(
        model,
        config,
        data,
        out / "stage1",
        target,
        ckpt_path=resume_from,
        callbacks=callbacks,
        extra=extra,
        **trainer.as_kwargs(),
    )
    wait_for_all_ranks()  # the other ranks read the checkpoint next (feature cache, evaluation)
    return target


def run_feature_cache(
    checkpoint: Path, config: ExperimentConfig, train: Sequence[Source], out: Path, trainer: TrainerOptions
) -> Path:
    """Run the frozen stage-1 model once over every training sequence; returns ``DIR/cache``.

    An interrupted extraction continues where it stopped (complete chunks are kept). In a DDP run
    each rank extracts its share of the sequences on its own device, and all wait for the whole
    cache before returning.
    """
    rank, world_size = rank_and_world_size()
    model, _ = load_model(checkpoint)
    model.to(trainer.device)
    sequences = [CacheSequence(source.name, SourceFrames(source), source.K) for source in train]
    mine = [source for i, source in enumerate(train) if i % world_size == rank]  # what extract gives this rank
    with frame_bar(sum(map(len, mine)), "feature cache", disable=trainer.quiet or rank != 0) as bar:
        extract(
            model.eval(),
            sequences,
            out / "cache",
            snippet_length=config.data.snippet_length,
            chunk_size=CACHE_CHUNK,
            on_chunk=_chunk_progress(bar, {source.name: len(source) for source in mine}),
            rank=rank,
            world_size=world_size,
        )
        bar.update(bar.total - bar.n)  # the chunks an earlier run had cached
    wait_for_all_ranks()
    return out / "cache"


def _chunk_progress(bar: tqdm, frames: dict[str, int]) -> Callable[[str, int, int], None]:
    """``extract``'s ``on_chunk``, advancing ``bar`` by the frames of each chunk written.

    Chunk k of a sequence of n frames in c chunks holds frames k * s .. min((k + 1) * s, n) - 1 with
    s = ``CACHE_CHUNK`` (or, for a cache that kept another layout, s = ceil(n / c)).
    """

    def on_chunk(name: str, k: int, count: int) -> None:
        n = frames[name]
        size = CACHE_CHUNK if math.ceil(n / CACHE_CHUNK) == count else math.ceil(n / count)
        bar.set_postfix_str(name, refresh=False)
        bar.update(min((k + 1) * size, n) - k * size)

    return on_chunk


def run_stage2(
    checkpoint: Path,
    cache: Path,
    config: ExperimentConfig,
    out: Path,
    trainer: TrainerOptions,
    *,
    sequences: Sequence[str],
    validation: Sequence[Source] = (),
    resume: bool = False,
) -> Path:
    """Stage 2: only the second layer, with L_long, on the cached ``sequences`` (the run's own
    training sequences; nothing else under ``cache`` is read). After every epoch the model streams
    through ``validation`` as in stage 1 (the sequences with ground truth; ``val/*`` scores and,
    with TensorBoard, trajectory images).

    With ``resume`` a finished stage 2 (``DIR/stage2/stage2.pt``, written once training ends) is
    kept when it was trained from this ``checkpoint``'s weights; otherwise a resumed stage 2 first
    verifies every file of the cache against its sha256 once (``python bench/run.py --only
    cache_verify`` gives the cost against the extraction's), rather than trusting chunks never
    read back."""
    target = out / "stage2" / "stage2.pt"
    if resume and target.exists() and _trained_from(target, checkpoint):
        say(f"stage 2: kept {target} (finished earlier)")
        return target
    if resume:
        from ltmvo.training.cache_reader import verify_cache

        verify_cache(cache)
        say(f"stage 2: verified the feature cache {cache}")
    resume_from = last_checkpoint(out / "stage2") if resume else None
    if resume_from is not None:
        say(f"stage 2: resuming from {resume_from}")
    heads = validation_sources(validation)
    callbacks = [StreamingValidation(heads, on="train", prefix="val", lengths=VALIDATION_LENGTHS)] if heads else []
    path = train_stage2(
        checkpoint,
        cache,
        out / "stage2",
        config=config,
        resume=resume,
        sequences=list(sequences),
        callbacks=callbacks,
        **trainer.as_kwargs(),
    )
    wait_for_all_ranks()  # rank 0 writes the checkpoint that every rank returns
    return path


def _trained_from(stage2: Path, stage1: Path) -> bool:
    """Whether the stage-2 checkpoint ``stage2`` records the weights of ``stage1`` as its start."""
    recorded = load_checkpoint(stage2).extra.get("stage1_state_dict_hash")
    return recorded == state_dict_hash(load_checkpoint(stage1).state_dict)


def stage1_key(config: ExperimentConfig) -> str:
    """What stage 1 depends on: everything but the name and the stage-2 settings."""
    d = config.to_dict()
    d.pop("name", None)
    d.pop("stage2", None)
    return json.dumps(d, sort_keys=True)


def run_method(
    config: ExperimentConfig,
    data: ExperimentData,
    out: Path,
    trainer: TrainerOptions,
    runs: dict[str, Path],
    *,
    resume: bool = False,
    init: Path | None = None,
    stage1_dir: Path | None = None,
) -> Path:
    """Train one variant (stage 1, and the cache and stage 2 when it has them) into ``out``.

    ``runs`` maps what a stage depends on to a checkpoint already trained in this process, so
    variants that share a stage (two-layer and two-stage share stage 1; the stage-2 lengths share
    stage 1 and its cache) train it once. Stage 1 and the cache go to ``stage1_dir`` (default
    ``out``): variants that share a stage 1 pass the same folder, so that a resumed run finds it
    whichever of them it runs. Returns the checkpoint to evaluate.
    """
    out.mkdir(parents=True, exist_ok=True)
    if is_global_zero():
        record_config(out, config, resume=resume)
    key1 = stage1_key(config)
    if key1 not in runs:
        home = out if stage1_dir is None else stage1_dir
        home.mkdir(parents=True, exist_ok=True)
        runs[key1] = run_stage1(config, data.train, data.test, home, trainer, resume=resume, init=init)
    stage1 = runs[key1]
    if not config.stage2.enabled:
        return stage1
    key2 = json.dumps({**config.to_dict(), "name": None}, sort_keys=True)
    if key2 not in runs:
        cache = run_feature_cache(stage1, config, data.train, stage1.parent, trainer)
        names = [source.name for source in data.train]
        runs[key2] = run_stage2(
            stage1, cache, config, out, trainer, sequences=names, validation=data.test, resume=resume
        )
    return runs[key2]


def evaluate_and_report(
    run: RunFolder, checkpoint: Path, test: Sequence[Source], method: str, trainer: TrainerOptions, stages: dict
) -> str:
    """Stream ``checkpoint`` through every test sequence beside the geometric baseline, write the
    metrics, trajectories and plots (``losses.png`` from the ``stages``' logs) into ``run``, and
    return the closing summary.

    The files are written beside the earlier invocation's and swapped in once all are written
    (:func:`~recipes.experiment.run_folder.staged_outputs`): a resumed run killed while it evaluates
    leaves the earlier evaluation whole."""
    results = evaluate_model(checkpoint, test, method, quiet=trainer.quiet, device=trainer.device, depth=True)
    results += evaluate_geometric(test, quiet=trainer.quiet)
    write_evaluation(run.path, results, primary=method, stages=stages)
    return closing_summary(run, results)


def write_evaluation(folder: Path, results: Sequence, *, primary: str, stages: dict[str, Path] | None = None) -> None:
    """:func:`~recipes.experiment.report.write_report` (and ``losses.png`` from the ``stages``' logs)
    into ``folder`` through :func:`~recipes.experiment.run_folder.staged_outputs`: the earlier
    evaluation there stays whole until this one has been written. Rank 0 writes; the other ranks,
    which have nothing to write, leave the folder as it is."""
    if not is_global_zero():
        return
    with staged_outputs(folder) as stage:
        write_report(stage, results, primary=primary)
        if stages is not None:
            plot_losses(stage, stages)
