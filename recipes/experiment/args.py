"""The parsed common options of the recipes: what the command line asks of a run.

:class:`RecipeArgs` is what :func:`~recipes.experiment.cli.parse_recipe_args` returns and what the
experiment layer (the data, the pipeline) reads; it imports neither torch nor Lightning.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ltmvo.config import ExperimentConfig, config_from_dict, experiment_preset, merge_config_dicts

if TYPE_CHECKING:
    import torch

__all__ = ["TrainerOptions", "RecipeArgs", "with_overrides"]


@dataclass(frozen=True)
class TrainerOptions:
    """How the training stages run (Lightning's ``accelerator``, ``devices``, ``strategy``); never
    what they compute."""

    accelerator: str = "auto"
    devices: int | str = 1
    strategy: str = "auto"
    #: machines of the run, each with ``devices`` devices (Lightning's ``num_nodes``)
    num_nodes: int = 1
    quiet: bool = False
    #: ``"csv"`` or ``"tensorboard"`` (the CSV log and TensorBoard event files with images).
    logger: str = "csv"
    #: TensorBoard's training steps between two image logs (build_trainer's LOG_IMAGES_EVERY).
    log_images_every: int = 100

    @property
    def device(self) -> torch.device:
        """Where this process runs inference (evaluation, feature cache): its GPU or the CPU."""
        from recipes.experiment.distributed import process_device

        return process_device(self.accelerator)

    def as_kwargs(self) -> dict[str, Any]:
        """The options as :func:`ltmvo.training.trainer.build_trainer` takes them."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class RecipeArgs:
    """Parsed common options (see ``--help`` of any recipe for their meaning).

    ``config`` is the effective configuration of the recipe's variant; ``overrides`` is what the
    command line changed in it (a partial nested dict), for recipes that train other variants too.
    """

    config: ExperimentConfig = field(default_factory=lambda: experiment_preset("two_stage", "tiny"))
    overrides: dict[str, Any] = field(default_factory=dict)
    train: tuple[str, ...] = ()
    test: tuple[str, ...] = ()
    split: str | None = None
    allow_missing: bool = False
    gt_dir: Path | None = None
    camera: int = 2
    fov_deg: float | None = None
    max_diff: float = 0.02
    preset: str = "tiny"
    out: Path = Path("runs")
    trainer: TrainerOptions = field(default_factory=TrainerOptions)
    resume: bool = False
    overwrite: bool = False
    depth: bool = False
    checkpoint: Path | None = None
    init: Path | None = None

    @property
    def data(self) -> str:
        """The kind of frame source (``config.data.source``)."""
        return self.config.data.source

    @property
    def root(self) -> Path | None:
        """The dataset root or video file (``config.data.root``)."""
        return None if self.config.data.root is None else Path(self.config.data.root)

    @property
    def stage1_options(self) -> dict[str, Any]:
        """How stage 1 starts: ``resume``, ``init`` (keywords of ``run_stage1``)."""
        return {"resume": self.resume, "init": self.init}

    @property
    def quiet(self) -> bool:
        return self.trainer.quiet

    @property
    def device(self) -> torch.device:
        return self.trainer.device

    def variant_config(self, variant: str) -> ExperimentConfig:
        """The preset of another ``variant`` with this command line's changes (its own name kept)."""
        changes = {k: v for k, v in self.overrides.items() if k != "name"}
        return with_overrides(experiment_preset(variant, self.preset), changes)


def with_overrides(config: ExperimentConfig, overrides: dict[str, Any]) -> ExperimentConfig:
    """``config`` with the nested (partial) dict ``overrides`` over it; ConfigError names a bad key."""
    return config_from_dict(merge_config_dicts(config.to_dict(), overrides))
