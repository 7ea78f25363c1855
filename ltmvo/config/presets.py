"""Presets: the paper's variants and ablations at a size (:func:`experiment_preset`), and the
deviations from the paper that the CPU sizes use (:data:`DEVIATIONS`, :func:`without_deviations`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from ltmvo.config.schema import (
    PROCEDURAL_INIT,
    ConfigError,
    DataConfig,
    ExperimentConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    SizePreset,
    Stage2Config,
)

__all__ = [
    "SIZE_PRESETS",
    "size_preset",
    "VARIANTS",
    "experiment_preset",
    "DEFAULT_RECIPE",
    "default_recipe_config",
    "Deviation",
    "DEVIATIONS",
    "without_deviations",
]

SIZE_PRESETS: dict[str, SizePreset] = {
    # the paper's KITTI setting: FlowNet-S and ResNet-18 at full width on 640 x 192
    "paper": SizePreset(192, 640, 1.0),
    # the default recipe's size: trains on a CPU (bench/tiny_step.py times its stage-1 step)
    "tiny": SizePreset(64, 128, 0.125),
    # the smallest sizes the networks accept, for tests
    "smoke": SizePreset(64, 64, 0.0625),
}


def size_preset(name: str) -> SizePreset:
    """The :class:`SizePreset` called ``name`` (``"paper"``, ``"tiny"`` or ``"smoke"``)."""
    try:
        return SIZE_PRESETS[name]
    except KeyError:
        raise ConfigError(f"size preset: expected one of {sorted(SIZE_PRESETS)}, got {name!r}") from None


VARIANTS: tuple[str, ...] = (
    "baseline",
    "one_layer",
    "two_layer",
    "two_stage",
    "no_cycle",
    "no_pose_features",
    "no_depth_features",
    "no_memory",
    "stage2_49",
    "stage2_73",
    "stage2_97",
    "l1",
)

# Optimisation per size: "paper" is the paper's schedule; the CPU sizes train far fewer steps, so
# at a higher rate.
_SIZE_OPTIM: dict[str, tuple[OptimConfig, Stage2Config, int]] = {
    "paper": (OptimConfig(), Stage2Config(), 2),
    "tiny": (
        # 3600 stage-1 steps: the depth net needs about 2500 to pass Abs Rel 0.15 (RESULTS.md)
        OptimConfig(lr=5e-4, lr_drop_epoch=20, epochs=24, steps_per_epoch=150),
        Stage2Config(lr=2e-4, lr_drop_epoch=8, epochs=10, steps_per_epoch=40),
        2,
    ),
    "smoke": (
        OptimConfig(lr=1e-3, lr_drop_epoch=None, epochs=2, steps_per_epoch=3),
        Stage2Config(snippets=2, lr=1e-3, lr_drop_epoch=None, epochs=1, steps_per_epoch=2),
        1,
    ),
}

# The tiny depth net at twice the pose net's channel scale (ModelConfig.depth_channel_scale, a deviation).
_TINY_DEPTH_WIDTH = 0.25

# Every third frame at 64 x 128 moves about as many pixels as consecutive frames at 640 x 192
# (DataConfig.stride, a deviation).
_STRIDE = {"paper": 1, "tiny": 3, "smoke": 1}


#: The variant and size preset of the default recipe, ``python recipes/two_stage.py``.
DEFAULT_RECIPE: tuple[str, str] = ("two_stage", "tiny")


@dataclass(frozen=True)
class Deviation:
    """A configuration field where a preset may leave the paper.

    The default recipe's value is read from its configuration (:data:`DEFAULT_RECIPE`);
    :mod:`ltmvo.config.deviations` writes the tables of README.md and docs/design.md from these.

    Attributes:
        section: the :class:`ExperimentConfig` section that holds the field.
        field: the field's name in that section.
        paper: the paper's value; the ``paper`` preset keeps it.
        why: one line: what the other value does and why a CPU preset takes it.
        results: the heading of the RESULTS.md section that measures it.
    """

    section: Literal["model", "data", "loss"]
    field: str
    paper: object
    why: str
    results: str

    @property
    def name(self) -> str:
        """``section.field``, as the recipes' ``--section.field`` options spell it."""
        return f"{self.section}.{self.field}"

    def value(self, config: ExperimentConfig) -> object:
        """The field's value in ``config``."""
        return getattr(getattr(config, self.section), self.field)

    def used_by(self, config: ExperimentConfig) -> bool:
        """Whether ``config`` sets the field away from the paper's value."""
        return self.value(config) != self.paper


_AGAIN = "Deviations measured again on the default recipe (2026-12-18)"
_CANDIDATES = "The pose side's candidates, each alone and combined (2026-12-18)"
_DEPTH_START = "The default recipe: the depth net pretrained, training frames resized, 3600 stage-1 steps (2026-12-25)"
_SECOND_LAYER_ALONE = "The method learns: the second layer's losses train the second layer alone (2026-12-17)"

#: Every deviation from the paper that a preset may set; the ``paper`` preset sets none.
DEVIATIONS: tuple[Deviation, ...] = (
    Deviation(
        "model",
        "first_layer_skip",
        False,
        "g1 also reads the reduced PEnc feature, so the motion reaches it while the cell's gates learn",
        "A deviation measured again at the default: `first_layer_skip`",
    ),
    Deviation(
        "model",
        "second_layer_residual",
        False,
        "g2 corrects the first layer's poses chained over the window instead of regressing T^_{0->t}",
        _AGAIN,
    ),
    Deviation(
        "model",
        "pose_init",
        None,
        "PEnc starts from FlowNet-S pretrained on generated flow; FlyingChairs weights cannot be had here",
        _CANDIDATES,
    ),
    Deviation(
        "model",
        "depth_init",
        None,
        "the depth net starts from the exact depth of generated primitive scenes; ImageNet weights cannot be had here",
        _DEPTH_START,
    ),
    Deviation(
        "model",
        "depth_channel_scale",
        None,
        "the depth net's own channel multiplier: at the pose net's 0.125 its finest maps have 2 channels",
        _AGAIN,
    ),
    Deviation(
        "data",
        "stride",
        1,
        "every third frame at 64x128 moves about as many pixels as consecutive frames at 640x192",
        _AGAIN,
    ),
    Deviation(
        "loss",
        "automask",
        True,
        "no auto-masking: nothing in the synthetic scenes moves with the camera, which is what it is for",
        _AGAIN,
    ),
    Deviation(
        "model",
        "second_layer_input_gradient",
        True,
        "the second layer reads PEnc, H_t, DEnc and frame 0's depth as constants: its losses train it alone",
        _SECOND_LAYER_ALONE,
    ),
)


def default_recipe_config() -> ExperimentConfig:
    """The configuration the default recipe trains with."""
    return experiment_preset(*DEFAULT_RECIPE)


def without_deviations(config: ExperimentConfig) -> ExperimentConfig:
    """``config`` with every field of :data:`DEVIATIONS` at the paper's value.

    Example:
        >>> tiny = default_recipe_config()
        >>> tiny.data.stride, without_deviations(tiny).data.stride
        (3, 1)
    """
    sections = {deviation.section: getattr(config, deviation.section) for deviation in DEVIATIONS}
    for deviation in DEVIATIONS:
        sections[deviation.section] = replace(sections[deviation.section], **{deviation.field: deviation.paper})
    return replace(config, **sections)


def experiment_preset(variant: str, size: str = "tiny") -> ExperimentConfig:
    """The configuration of one of the paper's variants or ablations at a size preset.

    Variants: ``"baseline"`` (pair pose net), ``"one_layer"``, ``"two_layer"`` (stage 1 only),
    ``"two_stage"`` (the full method); the ablations are ``"two_stage"`` with one change:
    ``"no_cycle"`` (w/o L_P), ``"no_pose_features"``, ``"no_depth_features"``, ``"no_memory"``,
    ``"stage2_49"`` / ``"stage2_73"`` / ``"stage2_97"`` (stage-2 sequences of M = 8 / 12 / 16
    snippets) and ``"l1"`` (rho with L1 instead of L2).

    Sizes: ``"paper"`` (640 x 192, full width, the paper's schedule), ``"tiny"`` and ``"smoke"``
    (CPU sizes: fewer epochs, higher learning rates; ``"tiny"`` renders its synthetic training
    sequences at 192 x 640 and resizes them, :attr:`DataConfig.native_train_renders`, takes every third frame, see
    :attr:`DataConfig.stride`, does not auto-mask, see :attr:`LossConfig.automask`,
    gives the recurrent nets' g1 the skip path of :attr:`ModelConfig.first_layer_skip` and g2 the residual of
    :attr:`ModelConfig.second_layer_residual`, starts PEnc from the procedural pretraining,
    :attr:`ModelConfig.pose_init`, and the depth net from the primitive-scene pretraining,
    :attr:`ModelConfig.depth_init`, widens the depth net, :attr:`ModelConfig.depth_channel_scale`, and lets
    the second layer's losses train the second layer alone,
    :attr:`ModelConfig.second_layer_input_gradient`;
    ``"smoke"`` also uses batch 1 and M = 2 snippets unless the variant fixes M).

    Example:
        >>> cfg = experiment_preset("no_memory", "smoke")
        >>> cfg.model.use_memory, cfg.stage2.enabled, cfg.data.height
        (False, True, 64)
    """
    if variant not in VARIANTS:
        raise ConfigError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    sizes = size_preset(size)
    optim, stage2, batch = _SIZE_OPTIM[size]
    # the tiny size renders the synthetic training sequences at 192 x 640 and resizes them, as the
    # test sequences and real frames are (DataConfig.native_train_renders); smoke keeps its speed
    data = DataConfig(
        height=sizes.height,
        width=sizes.width,
        batch_size=batch,
        stride=_STRIDE[size],
        native_train_renders=size == "tiny",
    )
    model = ModelConfig(pose_net="two_layer", channel_scale=sizes.channel_scale, memory_capacity=data.snippet_length)
    if size == "tiny" and variant != "baseline":  # the pair net has no first layer
        model = replace(model, first_layer_skip=True)  # see ModelConfig.first_layer_skip
    if size == "tiny" and variant not in ("baseline", "one_layer"):  # a second layer
        model = replace(model, second_layer_residual=True)  # see ModelConfig.second_layer_residual
    if size == "tiny":  # every variant alike, as the paper starts every PEnc from FlowNet-S weights
        model = replace(model, pose_init=PROCEDURAL_INIT)  # see ModelConfig.pose_init
        model = replace(model, depth_init=PROCEDURAL_INIT)  # see ModelConfig.depth_init
        model = replace(model, depth_channel_scale=_TINY_DEPTH_WIDTH)  # see ModelConfig.depth_channel_scale
    loss = LossConfig(automask=size != "tiny")  # LossConfig.automask
    if size == "tiny" and variant not in ("baseline", "one_layer"):
        # the second layer's losses train the second layer only: see ModelConfig.second_layer_input_gradient
        model = replace(model, second_layer_input_gradient=False)
    if variant in ("baseline", "one_layer"):
        model = replace(model, pose_net=variant)
        loss = replace(loss, use_abs_appearance=False, use_cycle=False)
        stage2 = replace(stage2, enabled=False)
    elif variant == "two_layer":
        stage2 = replace(stage2, enabled=False)
    elif variant == "no_cycle":
        loss = replace(loss, use_cycle=False)
    elif variant == "no_pose_features":
        model = replace(model, use_pose_features=False)
    elif variant == "no_depth_features":
        model = replace(model, use_depth_features=False)
    elif variant == "no_memory":
        model = replace(model, use_memory=False)
    elif variant.startswith("stage2_"):
        frames = int(variant.removeprefix("stage2_"))
        stage2 = replace(stage2, snippets=(frames - 1) // (data.snippet_length - 1))
    elif variant == "l1":
        loss = replace(loss, norm="l1")
    return ExperimentConfig(f"{variant}-{size}", model, data, loss, optim, stage2)
