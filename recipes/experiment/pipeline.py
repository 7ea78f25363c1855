"""The steps a recipe chains: stage 1, the stage-2 feature cache, stage 2, evaluation.

Each step reads its inputs from, and writes its outputs into, the run folder, so a recipe is a
short sequence of calls and an interrupted run continues (``--resume``) where it stopped:

    DIR/config.yaml                       the experiment
    DIR/stage1/  checkpoints/ logs/        Lightning checkpoints (last.ckpt) and CSV logs
    DIR/stage1.pt                         the stage-1 model (ltmvo checkpoint, weights only)
    DIR/cache/                            the stage-2 feature cache of the training sequences
    DIR/stage2/ ... DIR/stage2.pt         stage 2 likewise
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from envs.sources.base import Source
from envs.validation import StreamingValidation
from ltmvo.config import ExperimentConfig, save_config
from ltmvo.nn.vo_model import VOModel
from ltmvo.pretraining.checkpoint import load_pose_init
from ltmvo.training.checkpoints import CheckpointError, load_model, save_checkpoint
from ltmvo.training.feature_cache import CacheSequence, extract
from ltmvo.training.stage1 import Stage1System
from ltmvo.training.stage2 import train_stage2
from ltmvo.training.trainer import build_trainer, last_checkpoint
from recipes.experiment.cli import RecipeArgs
from recipes.experiment.data import ExperimentData
from recipes.experiment.distributed import rank_and_world_size, wait_for_all_ranks

VALIDATION_FRAMES = 300
# Segment lengths of the validation's relative errors over those frames (not the KITTI figures).
VALIDATION_LENGTHS = tuple(25.0 * k for k in range(1, 9))

__all__ = [
    "SourceFrames",
    "initial_model",
    "prepare_run",
    "run_stage1",
    "run_feature_cache",
    "run_stage2",
    "trainer_options",
    "run_method",
    "with_seed",
    "with_pose_init",
]


def trainer_options(args: RecipeArgs) -> dict:
    """The Lightning options every stage takes from the command line."""
    return {"accelerator": args.accelerator, "devices": args.devices, "strategy": args.strategy, "quiet": args.quiet}


def with_seed(config: ExperimentConfig, seed: int) -> ExperimentConfig:
    """``config`` trained from another seed."""
    return replace(config, optim=replace(config.optim, seed=seed))


def with_pose_init(config: ExperimentConfig, path: Path | None) -> ExperimentConfig:
    """``config`` with PEnc started from the FlowNet-S checkpoint ``path`` (``--pose-init``; ``None``:
    ``config`` as it is). The path is recorded absolute."""
    if path is None:
        return config
    return replace(config, model=replace(config.model, pose_init=str(Path(path).resolve())))


def prepare_run(config: ExperimentConfig, args: RecipeArgs) -> tuple[ExperimentConfig, Path]:
    """The configuration with the command line's seed (and ``--stride``, ``--pose-init``), and the run
    folder, where it is recorded (``DIR/config.yaml``)."""
    config = with_seed(config, args.seed)
    if args.stride is not None:
        config = replace(config, data=replace(config.data, stride=args.stride))
    config = with_pose_init(config, args.pose_init)
    args.out.mkdir(parents=True, exist_ok=True)
    save_config(args.out / "config.yaml", config)
    return config, args.out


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
            (``pose_init``, where each started, does not count).
    """
    model, saved = load_model(path)
    if replace(saved.model, pose_init=None) != replace(config.model, pose_init=None):
        theirs, ours = asdict(saved.model), asdict(config.model)
        differ = sorted(k for k in ours if theirs.get(k) != ours[k] and k != "pose_init")
        raise CheckpointError(
            f"{path}: --init needs the same networks as this run; these model settings differ: "
            + ", ".join(f"{k} ({theirs.get(k)!r} there, {ours[k]!r} here)" for k in differ)
        )
    return model.train()


def run_stage1(
    config: ExperimentConfig, train: Sequence[Source], validation: Sequence[Source], out: Path, args: RecipeArgs
) -> Path:
    """Stage 1: depth and pose nets trained jointly with L_full on N-frame snippets.

    The model starts from ``--init`` when given, else with PEnc from ``config.model.pose_init``
    when set. Validation runs the model as a streaming agent through ``VOSequenceEnv`` on
    ``validation`` after every epoch. Returns the path of ``DIR/stage1.pt``.
    """
    from envs.snippets import SnippetDataModule

    target = out / "stage1.pt"
    if target.exists() and args.resume:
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
    torch.manual_seed(config.optim.seed)
    model = VOModel.from_config(config.model) if args.init is None else initial_model(args.init, config)
    if args.init is None and config.model.pose_init is not None:
        load_pose_init(model, config.model.pose_init)
    system = Stage1System(model, config)
    # Streaming validation on the first VALIDATION_FRAMES frames of each held-out sequence keeps its
    # cost per epoch bounded; the final evaluation runs the whole sequences.
    heads = [source[:VALIDATION_FRAMES] for source in validation]
    callbacks = [StreamingValidation(heads, on="train", prefix="val", lengths=VALIDATION_LENGTHS)] if heads else []
    trainer = build_trainer(
        config,
        out / "stage1",
        steps_per_epoch=config.optim.steps_per_epoch,
        callbacks=callbacks,
        **trainer_options(args),
    )
    resume_from = last_checkpoint(out / "stage1") if args.resume else None
    trainer.fit(system, datamodule=data, ckpt_path=resume_from, weights_only=True)
    if trainer.is_global_zero:
        extra = {} if args.init is None else {"initialised_from": str(args.init)}
        save_checkpoint(target, system.model, config, stage=1, extra=extra)
    wait_for_all_ranks()  # the other ranks read the checkpoint next (feature cache, evaluation)
    return target


def run_feature_cache(
    checkpoint: Path, config: ExperimentConfig, train: Sequence[Source], out: Path, args: RecipeArgs
) -> Path:
    """Run the frozen stage-1 model once over every training sequence; returns ``DIR/cache``.

    An interrupted extraction continues where it stopped (complete chunks are kept). In a DDP run
    each rank extracts its share of the sequences on its own device, and all wait for the whole
    cache before returning.
    """
    rank, world_size = rank_and_world_size()
    model, _ = load_model(checkpoint)
    model.to(args.device)
    sequences = [CacheSequence(source.name, SourceFrames(source), source.K) for source in train]
    with tqdm(desc="feature cache", unit="chunk", disable=args.quiet or rank != 0) as bar:

        def progress(name: str, k: int, total: int) -> None:
            bar.total = total
            bar.set_postfix_str(name)
            bar.n = k
            bar.refresh()

        extract(
            model.eval(),
            sequences,
            out / "cache",
            snippet_length=config.data.snippet_length,
            on_chunk=progress,
            rank=rank,
            world_size=world_size,
        )
    wait_for_all_ranks()
    return out / "cache"


def run_stage2(checkpoint: Path, cache: Path, config: ExperimentConfig, out: Path, args: RecipeArgs) -> Path:
    """Stage 2: only the second layer, on long sequences from the cache, with L_long."""
    path = train_stage2(checkpoint, cache, out / "stage2", config=config, resume=args.resume, **trainer_options(args))
    wait_for_all_ranks()  # rank 0 writes the checkpoint that every rank returns
    return path


def _stage1_key(config: ExperimentConfig) -> str:
    """What stage 1 depends on: everything but the name and the stage-2 settings."""
    d = config.to_dict()
    d.pop("name", None)
    d.pop("stage2", None)
    d.get("data", {}).pop("stage2_snippets", None)
    return json.dumps(d, sort_keys=True)


def run_method(
    config: ExperimentConfig, data: ExperimentData, out: Path, args: RecipeArgs, runs: dict[str, Path]
) -> Path:
    """Train one variant (stage 1, and the cache and stage 2 when it has them) into ``out``.

    ``runs`` maps what a stage depends on to a checkpoint already trained in this process, so
    variants that share a stage (two-layer and two-stage share stage 1; the stage-2 lengths share
    stage 1 and its cache) train it once. Returns the checkpoint to evaluate.
    """
    out.mkdir(parents=True, exist_ok=True)
    save_config(out / "config.yaml", config)
    key1 = _stage1_key(config)
    if key1 not in runs:
        runs[key1] = run_stage1(config, data.train, data.test, out, args)
    stage1 = runs[key1]
    if not config.stage2.enabled:
        return stage1
    key2 = json.dumps({**config.to_dict(), "name": None}, sort_keys=True)
    if key2 not in runs:
        cache = run_feature_cache(stage1, config, data.train, stage1.parent, args)
        runs[key2] = run_stage2(stage1, cache, config, out, args)
    return runs[key2]
