"""Presets: the paper's variants and ablations at a size (:func:`experiment_preset`), and the
deviations from the paper that the CPU sizes use (:data:`DEVIATIONS`, :func:`without_deviations`).

RESULTS.md gives the measurements behind each CPU-size choice.
"""

from __future__ import annotations

from dataclasses import replace

from ltmvo.config.schema import (
    ConfigError,
    DataConfig,
    ExperimentConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    SizePreset,
    Stage2Config,
)

__all__ = ["SIZE_PRESETS", "size_preset", "VARIANTS", "experiment_preset", "DEVIATIONS", "without_deviations"]

SIZE_PRESETS: dict[str, SizePreset] = {
    # the paper's KITTI setting: FlowNet-S and ResNet-18 at full width on 640 x 192
    "paper": SizePreset(192, 640, 1.0),
    # a full stage-1 training step on two 7-frame snippets in about 0.7 s on a 2-core CPU, of
    # which the networks take under 0.1 s and L_full (full-resolution warps at 4 scales) the rest;
    # bench/tiny_step.py measures both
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

# Optimisation per size. "paper" is the paper's schedule. The CPU sizes train far fewer epochs on
# far fewer snippets, so they use a higher rate (and drop it late) to get somewhere within a CPU
# budget of minutes; tests overfit one snippet at "smoke" in a few dozen steps.
_SIZE_OPTIM: dict[str, tuple[OptimConfig, Stage2Config, int]] = {
    "paper": (OptimConfig(), Stage2Config(), 2),
    # about 30 minutes for the whole two-stage recipe on a 2-core CPU (README, RESULTS.md)
    "tiny": (
        OptimConfig(lr=5e-4, lr_drop_epoch=8, epochs=10, steps_per_epoch=150),
        Stage2Config(lr=2e-4, lr_drop_epoch=8, epochs=10, steps_per_epoch=40),
        2,
    ),
    # seconds: recipes end to end in tests
    "smoke": (
        OptimConfig(lr=1e-3, lr_drop_epoch=None, epochs=2, steps_per_epoch=3),
        Stage2Config(snippets=2, lr=1e-3, lr_drop_epoch=None, epochs=1, steps_per_epoch=2),
        1,
    ),
}


# measured: with masking from step 0 the tiny pose net's translations pointed away from the true
# motion after 300 steps (cosine -0.15 to -0.2, every setting tried); without it, cosine 0.999
_AUTOMASK_FROM_STEP = {"paper": 0, "tiny": 300, "smoke": 0}

# Frame step per size. At 64 x 128 a 10 Hz driving sequence turns by about 0.4 deg (0.5 px) per
# frame; measured: the tiny pose net, even supervised with the true poses, did not learn the turns
# or the speed from consecutive frames in 1500 steps (correlation about 0.1), and did from every
# third frame within 800 (0.9). Every third frame moves about as many pixels at 64 x 128 as
# consecutive frames do at the paper's 640 x 192.
_STRIDE = {"paper": 1, "tiny": 3, "smoke": 1}


# Deviations from the paper, as (section, field, the paper's value); the CPU presets may set them
# (README and RESULTS.md list each one the default recipe uses, with its measured effect).
DEVIATIONS: tuple[tuple[str, str, object], ...] = (
    ("model", "first_layer_skip", False),
    ("model", "second_layer_residual", False),
    ("data", "stride", 1),
    ("loss", "automask_from_step", 0),
)


def without_deviations(config: ExperimentConfig) -> ExperimentConfig:
    """``config`` with every field of :data:`DEVIATIONS` at the paper's value."""
    sections = {name: getattr(config, name) for name in {section for section, _, _ in DEVIATIONS}}
    for section, name, paper in DEVIATIONS:
        sections[section] = replace(sections[section], **{name: paper})
    return replace(config, **sections)


def experiment_preset(variant: str, size: str = "tiny") -> ExperimentConfig:
    """The configuration of one of the paper's variants or ablations at a size preset.

    Variants: ``"baseline"`` (pair pose net), ``"one_layer"``, ``"two_layer"`` (stage 1 only),
    ``"two_stage"`` (the full method); the ablations are ``"two_stage"`` with one change:
    ``"no_cycle"`` (w/o L_P), ``"no_pose_features"``, ``"no_depth_features"``, ``"no_memory"``,
    ``"stage2_49"`` / ``"stage2_73"`` / ``"stage2_97"`` (stage-2 sequences of M = 8 / 12 / 16
    snippets) and ``"l1"`` (rho with L1 instead of L2).

    Sizes: ``"paper"`` (640 x 192, full width, the paper's schedule), ``"tiny"`` and ``"smoke"``
    (CPU sizes: fewer epochs, higher learning rates; ``"tiny"`` takes every third frame, see
    :attr:`DataConfig.stride`, starts auto-masking after 300 stage-1 steps, see
    :attr:`LossConfig.automask_from_step`, and gives the recurrent nets' g1 the skip path of
    :attr:`ModelConfig.first_layer_skip`; ``"smoke"`` also uses batch 1 and
    M = 2 snippets unless the variant fixes M).

    Example:
        >>> cfg = experiment_preset("no_memory", "smoke")
        >>> cfg.model.use_memory, cfg.stage2.enabled, cfg.data.height
        (False, True, 64)
    """
    if variant not in VARIANTS:
        raise ConfigError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    sizes = size_preset(size)
    optim, stage2, batch = _SIZE_OPTIM[size]
    data = DataConfig(
        height=sizes.height, width=sizes.width, batch_size=batch, stage2_snippets=stage2.snippets, stride=_STRIDE[size]
    )
    model = ModelConfig(variant="two_layer", width=sizes.width_multiplier, memory_capacity=data.snippet_length)
    if size == "tiny" and variant != "baseline":  # the pair net has no first layer
        model = replace(model, first_layer_skip=True)  # see ModelConfig.first_layer_skip
    if size == "tiny" and variant not in ("baseline", "one_layer"):  # a second layer
        model = replace(model, second_layer_residual=True)  # see ModelConfig.second_layer_residual
    loss = LossConfig(automask_from_step=_AUTOMASK_FROM_STEP[size])
    if variant in ("baseline", "one_layer"):
        model = replace(model, variant=variant)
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
        snippets = (frames - 1) // (data.snippet_length - 1)
        data = replace(data, stage2_snippets=snippets)
        stage2 = replace(stage2, snippets=snippets)
    elif variant == "l1":
        loss = replace(loss, norm="l1")
    return ExperimentConfig(f"{variant}-{size}", model, data, loss, optim, stage2)
