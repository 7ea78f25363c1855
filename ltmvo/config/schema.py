"""The configuration schema: frozen dataclasses of plain values, so ``Cls(**dataclasses.asdict(cfg)) == cfg``.

An :class:`ExperimentConfig` gathers everything a run needs: the networks (:class:`ModelConfig`),
the data (:class:`DataConfig`), the objective (:class:`LossConfig`), stage-1 optimisation
(:class:`OptimConfig`) and stage 2 (:class:`Stage2Config`). Each class checks its values on
construction and raises :class:`ConfigError` naming the field.

The networks a :class:`ModelConfig` describes are built where they live:
:func:`ltmvo.nn.pose_net.build_pose_net` and :func:`ltmvo.nn.depth_net.build_depth_net`.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

from ltmvo.errors import LtmvoError

__all__ = [
    "ConfigError",
    "ConfigWarning",
    "DATA_SOURCES",
    "PROCEDURAL_INIT",
    "ModelConfig",
    "SizePreset",
    "DataConfig",
    "LossConfig",
    "Schedule",
    "OptimConfig",
    "Stage2Config",
    "ExperimentConfig",
]

PoseNetKind = Literal["baseline", "one_layer", "two_layer"]
MemoryQuery = Literal["prev_second_layer", "current_first_layer"]
DataSource = Literal["synthetic", "kitti_odometry", "kitti_raw", "tum", "video"]
# The frame sources ``envs`` provides, by the name a config records (ltmvo itself never reads frames).
DATA_SOURCES: tuple[str, ...] = typing.get_args(DataSource)
#: :attr:`ModelConfig.pose_init` and :attr:`ModelConfig.depth_init` naming the built-in procedural
#: pretrainings (:mod:`ltmvo.pretraining`).
PROCEDURAL_INIT = "procedural"


class ConfigError(LtmvoError, ValueError):
    """A configuration value is out of its allowed set or range."""


class ConfigWarning(UserWarning):
    """A config file or a checkpoint's stored config uses a field's earlier name, or a retired field."""


def _choice(name: str, value: object, allowed: tuple[object, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name}: expected one of {list(allowed)}, got {value!r}")


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{name}: expected > 0, got {value!r}")


@dataclass(frozen=True)
class ModelConfig:
    """The pose and depth networks (Zou et al., Sec. 3.2; sizes the paper omits: docs/design.md).

    Channel counts are at scale 1.0; every network multiplies them by ``channel_scale``.

    Attributes:
        pose_net: ``"baseline"`` (pair pose net), ``"one_layer"`` or ``"two_layer"`` ConvLSTM (an
            experiment's variant, :data:`~ltmvo.config.VARIANTS`, is one of these with its settings).
        channel_scale: channel multiplier of all networks (1.0: FlowNet-S, ResNet-18, Monodepth2 decoder).
        use_memory: two-layer only: read the memory (False: "w/o memory buffer", M_t = H_t).
        use_pose_features: two-layer only: fuse PEnc(I_0, I_t) ("w/o pose features" when False).
        use_depth_features: two-layer only: fuse DEnc(I_0), DEnc(I_t) ("w/o depth features").
        memory_query: q of the readout: previous second-layer hidden state or current H_t.
        memory_capacity: memory slots: the snippet length, as in the paper (a recipe's or a config
            file's ``data.snippet_length`` sets it too, unless it names its own).
        memory_temperature: softmax temperature of the readout (1.0: plain softmax of cosines).
        reduce_channels: 1x1 reduction of PEnc before layer 1 (also the baseline head's channels).
        hidden_channels: layer-1 ConvLSTM hidden channels.
        second_hidden_channels: layer-2 ConvLSTM hidden channels.
        fusion_channels: output of layer 2's 3x3 fusion conv.
        kernel_size: ConvLSTM kernels (the paper's 3). At 64 x 128 the cells work on PEnc's last map,
            a 1 x 2 grid, where a 3 x 3 kernel reads mostly zero padding; 1 gives each cell a
            per-pixel LSTM there.
        first_layer_skip: the first layer's pose head g1 reads GAP(cat(O_t, reduce(PEnc(I_{t-1}, I_t)))),
            the cell's output beside its input, so that the motion reaches g1 while the cell's gates
            are still untrained. The paper's g1 reads GAP(O_t) alone (False); True is a deviation
            (:data:`~ltmvo.config.DEVIATIONS`).
        second_layer_residual: g2's 6-vector corrects the first layer's poses chained over the
            window, T^_{0->t} = exp(g2) T^_{t-1->t} ... T^_{0->1}, so that the second layer starts
            from the first layer's estimate and learns what long-term context adds; the chained poses
            are held constant, so the first layer learns from L_A alone. The paper's g2 regresses
            T^_{0->t} itself (False); True is a deviation (:data:`~ltmvo.config.DEVIATIONS`).
        second_layer_input_gradient: whether the second layer's losses (L_{A,abs}, L_P, L_long) train
            what feeds it: PEnc, the first layer (through H_t) and DEnc (through its maps and through
            frame 0's disparity in L_{A,abs}). The paper trains end to end (True). False, a
            deviation (:data:`~ltmvo.config.DEVIATIONS`): the second layer reads them as constants
            and learns on top of them, and L_{A,abs} warps with frame 0's depth held constant, while
            PEnc, the first layer and the depth net learn from L_A and L_S alone, as in the
            one-layer net.
        depth_layers: ResNet depth of the depth encoder (18 or 34).
        depth_channel_scale: the channel multiplier of the depth net (DEnc and its decoder) alone,
            in place of ``channel_scale``; at 0.125 the decoder's finest maps have 2 channels.
            ``None``: ``channel_scale``, as the paper, whose networks share one scale (1.0); set, a
            deviation (:data:`~ltmvo.config.DEVIATIONS`).
        pose_init: where PEnc's weights start. ``"procedural"``: FlowNet-S pretrained on
            procedurally generated flow (:mod:`ltmvo.pretraining`, trained on first use and cached;
            :func:`ltmvo.pretraining.resolve_pose_init`), a deviation
            (:data:`~ltmvo.config.DEVIATIONS`). A file path: a FlowNet-S
            checkpoint (FlowNetPytorch's FlyingChairs weights, the paper's initialisation, which
            cannot be downloaded here, or a pretraining checkpoint). ``None``: FlowNet's random
            initialisation. Building the networks never reads it; the recipes' stage 1 does.
        depth_init: where the depth net's weights start. ``"procedural"``: DEnc and its decoder
            pretrained on the exact depth of generated primitive scenes
            (:mod:`ltmvo.pretraining.depth_train`, trained on first use and cached;
            :func:`ltmvo.pretraining.resolve_depth_init`), a deviation
            (:data:`~ltmvo.config.DEVIATIONS`). A file path: such a checkpoint, or
            torchvision ResNet weights for DEnc alone (the paper's ImageNet start, which cannot be
            downloaded here). ``None``: random initialisation. Read by the recipes' stage 1, as
            ``pose_init`` is.
    """

    pose_net: PoseNetKind = "two_layer"
    channel_scale: float = 1.0
    use_memory: bool = True
    use_pose_features: bool = True
    use_depth_features: bool = True
    memory_query: MemoryQuery = "prev_second_layer"
    memory_capacity: int = 7
    memory_temperature: float = 1.0
    reduce_channels: int = 256
    hidden_channels: int = 256
    second_hidden_channels: int = 256
    fusion_channels: int = 256
    kernel_size: int = 3
    first_layer_skip: bool = False
    second_layer_residual: bool = False
    second_layer_input_gradient: bool = True
    depth_layers: int = 18
    depth_channel_scale: float | None = None
    pose_init: str | None = None
    depth_init: str | None = None

    @property
    def depth_net_channel_scale(self) -> float:
        """The depth net's channel multiplier: :attr:`depth_channel_scale`, or :attr:`channel_scale` when None."""
        return self.channel_scale if self.depth_channel_scale is None else self.depth_channel_scale

    def __post_init__(self) -> None:
        _choice("pose_net", self.pose_net, ("baseline", "one_layer", "two_layer"))
        _choice("memory_query", self.memory_query, ("prev_second_layer", "current_first_layer"))
        _choice("depth_layers", self.depth_layers, (18, 34))
        for name in ("pose_init", "depth_init"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ConfigError(f"{name}: expected a file path (str), {PROCEDURAL_INIT!r} or None, got {value!r}")
        for name in (
            "use_memory",
            "use_pose_features",
            "use_depth_features",
            "first_layer_skip",
            "second_layer_residual",
            "second_layer_input_gradient",
        ):
            _choice(name, getattr(self, name), (True, False))
        for name in (
            "channel_scale",
            "memory_temperature",
            "memory_capacity",
            "reduce_channels",
            "hidden_channels",
            "second_hidden_channels",
            "fusion_channels",
        ):
            _positive(name, getattr(self, name))
        if self.depth_channel_scale is not None:
            _positive("depth_channel_scale", self.depth_channel_scale)
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ConfigError(f"kernel_size: expected an odd positive integer, got {self.kernel_size!r}")
        if (
            self.pose_net == "two_layer"
            and self.use_memory
            and self.memory_query == "prev_second_layer"
            and self.second_hidden_channels != self.hidden_channels
        ):
            raise ConfigError(
                "second_hidden_channels: must equal hidden_channels when memory_query is "
                f"'prev_second_layer' (the query is compared with first-layer states), got "
                f"{self.second_hidden_channels} vs {self.hidden_channels}"
            )


@dataclass(frozen=True)
class SizePreset:
    """Input size and networks' channel scale that go together.

    Attributes:
        height: image height in pixels (a multiple of 32, for the depth decoder).
        width: image width in pixels (a multiple of 32).
        channel_scale: :attr:`ModelConfig.channel_scale` for this size.
    """

    height: int
    width: int
    channel_scale: float

    def __post_init__(self) -> None:
        for name in ("height", "width"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 32 or value % 32:
                raise ConfigError(f"{name}: expected a positive multiple of 32, got {value!r}")
        _positive("channel_scale", self.channel_scale)


def _non_negative(name: str, value: float) -> None:
    if not value >= 0:
        raise ConfigError(f"{name}: expected >= 0, got {value!r}")


def _positive_int(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{name}: expected a positive integer, got {value!r}")


def _non_negative_int(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{name}: expected an integer >= 0, got {value!r}")


@dataclass(frozen=True)
class DataConfig:
    """Snippets and sequences drawn from the frame sources (Zou et al., Sec. 4).

    Attributes:
        source: the kind of frame source the recipes build: synthetic, kitti_odometry, kitti_raw,
            tum or video (``envs`` resolves the name, ltmvo itself never reads frames).
        root: where the source's files are (a dataset folder or a video file), absolute; None for
            the synthetic sequences, which are rendered.
        snippet_length: N, frames of a stage-1 snippet (the paper: 7).
        height: image height in pixels (a multiple of 32).
        width: image width in pixels (a multiple of 32).
        augment: colour augmentation of the network inputs (the losses see the raw frames).
        stride: frame step (1: consecutive frames, as the paper); recipes take every ``stride``-th
            frame of the training and the test sequences alike, so that the motion between the frames
            a network sees is the same in both. Above 1, a deviation (:data:`~ltmvo.config.DEVIATIONS`):
            every third frame at 64 x 128 moves about as many pixels as consecutive frames at the
            paper's 640 x 192.
        batch_size: snippets per batch (the paper: 2).
        num_workers: DataLoader worker processes.
        native_train_renders: the synthetic training sequences are rendered at the test sequences'
            native 192 x 640 and resized to the working size, as the test sequences and real frames
            (the paper's KITTI frames, resized to 640 x 192) are; False renders them at the working
            size directly, which point-samples the scene. No effect where the working size is the
            native one, nor on real sources, whose frames are always resized.
    """

    source: DataSource = "synthetic"
    root: str | None = None
    snippet_length: int = 7
    height: int = 192
    width: int = 640
    augment: bool = True
    stride: int = 1
    batch_size: int = 2
    num_workers: int = 0
    native_train_renders: bool = False

    def __post_init__(self) -> None:
        _choice("source", self.source, DATA_SOURCES)
        if self.root is not None and (not isinstance(self.root, str) or not self.root):
            raise ConfigError(f"root: expected a path (str) or None, got {self.root!r}")
        if isinstance(self.snippet_length, bool) or not isinstance(self.snippet_length, int) or self.snippet_length < 3:
            raise ConfigError(
                f"snippet_length: expected an integer >= 3 (L_A needs t-1, t, t+1), got {self.snippet_length!r}"
            )
        for name in ("stride", "batch_size"):
            _positive_int(name, getattr(self, name))
        for name in ("height", "width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 32 or value % 32:
                raise ConfigError(f"{name}: expected a positive multiple of 32, got {value!r}")
        _non_negative_int("num_workers", self.num_workers)
        _choice("augment", self.augment, (True, False))
        _choice("native_train_renders", self.native_train_renders, (True, False))


@dataclass(frozen=True)
class LossConfig:
    """The objectives' settings (paper eqs. 2, 8-10; choices the paper leaves open: docs/design.md).

    Attributes:
        alpha: SSIM weight in rho (0.85).
        norm: ``"l1"`` or ``"l2"``, the pixel term of rho (the paper: L2; Monodepth2: L1).
        smoothness_weight: lambda_1 (1e-3).
        cycle_weight: lambda_2 (1e-3).
        automask: Monodepth2's auto-masking on/off: pixels that the unwarped source explains better
            than any warp leave the minimum. The paper masks (True). Off, a deviation
            (:data:`~ltmvo.config.DEVIATIONS`): the synthetic scenes are a static world seen from a
            camera that always moves, with nothing that moves with the camera, which masking is for.
        min_depth: the depth range of ``disp_to_depth``, near end (metres).
        max_depth: the depth range of ``disp_to_depth``, far end (metres).
        use_abs_appearance: include L_{A,abs} (two-layer variants; dropped anyway without T^_{0->t}).
        use_cycle: include L_P (two-layer variants, not "w/o cycle consistency").
        scales: how many of the finest scales enter L_A and L_S (4: scales 0..3, as Monodepth2);
            when fewer disparities are given, all of them are used.
    """

    alpha: float = 0.85
    norm: Literal["l1", "l2"] = "l2"
    smoothness_weight: float = 1e-3
    cycle_weight: float = 1e-3
    automask: bool = True
    min_depth: float = 0.1
    max_depth: float = 100.0
    use_abs_appearance: bool = True
    use_cycle: bool = True
    scales: int = 4

    def __post_init__(self) -> None:
        _choice("norm", self.norm, ("l1", "l2"))
        for name in ("automask", "use_abs_appearance", "use_cycle"):
            _choice(name, getattr(self, name), (True, False))
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"alpha: expected a value in [0, 1], got {self.alpha!r}")
        for name in ("smoothness_weight", "cycle_weight"):
            _non_negative(name, getattr(self, name))
        _positive("min_depth", self.min_depth)
        if not self.max_depth > self.min_depth:
            raise ConfigError(f"max_depth: expected > min_depth = {self.min_depth!r}, got {self.max_depth!r}")
        _positive_int("scales", self.scales)


@dataclass(frozen=True)
class Schedule:
    """Adam with one step decay of the learning rate: what stage 1 and stage 2 each set.

    Attributes:
        lr: Adam's learning rate (the paper: 5e-5).
        lr_drop_epoch: the epoch after which the rate is multiplied by ``lr_drop_factor``
            (the paper: 15, so 5e-6 from epoch 16 on); None keeps it constant.
        lr_drop_factor: the decay factor (0.1).
        epochs: training epochs (the paper: 20).
        steps_per_epoch: optimiser steps per epoch, or None for whole passes over the data (the
            paper's epochs); CPU presets bound an epoch's cost with it.
    """

    lr: float = 5e-5
    lr_drop_epoch: int | None = 15
    lr_drop_factor: float = 0.1
    epochs: int = 20
    steps_per_epoch: int | None = None

    def __post_init__(self) -> None:
        _positive("lr", self.lr)
        _positive_int("epochs", self.epochs)
        if self.lr_drop_epoch is not None:
            _positive_int("lr_drop_epoch", self.lr_drop_epoch)
        if self.steps_per_epoch is not None:
            _positive_int("steps_per_epoch", self.steps_per_epoch)
        if not 0.0 < self.lr_drop_factor <= 1.0:
            raise ConfigError(f"lr_drop_factor: expected a value in (0, 1], got {self.lr_drop_factor!r}")


@dataclass(frozen=True)
class OptimConfig(Schedule):
    """Stage-1 optimisation: the :class:`Schedule`, gradient clipping and the seed.

    Attributes:
        gradient_clip: clip the gradients' global norm to this value, or None.
        seed: seeds Python, NumPy and torch (``pl.seed_everything``), data workers included.
    """

    gradient_clip: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.gradient_clip is not None:
            _positive("gradient_clip", self.gradient_clip)
        _non_negative_int("seed", self.seed)


@dataclass(frozen=True)
class Stage2Config(Schedule):
    """Stage 2: only the second layer trains, with L_long on long sequences (paper Sec. 3.3), on
    its own :class:`Schedule` (its epochs pass over the feature cache).

    Attributes:
        enabled: whether the experiment runs stage 2 (only two-layer models have a second layer).
        snippets: M, snippets of N frames per training sequence; a sequence spans M (N-1) + 1
            frames (16 -> 97, :attr:`ExperimentConfig.stage2_length`).
        truncate_every: truncated back-propagation through time every this many snippets; None
            back-propagates through the whole sequence.
    """

    enabled: bool = True
    snippets: int = 16
    truncate_every: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        _choice("enabled", self.enabled, (True, False))
        _positive_int("snippets", self.snippets)
        if self.truncate_every is not None:
            _positive_int("truncate_every", self.truncate_every)


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything one experiment uses; what checkpoints and run directories record.

    Attributes:
        name: a label for the run (presets: ``"<variant>-<size>"``).
        model: the networks.
        data: snippets, sequences and image size.
        loss: the objectives.
        optim: stage-1 optimisation.
        stage2: stage-2 training (``enabled=False`` for variants without it).
    """

    name: str = "two_stage-paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    stage2: Stage2Config = field(default_factory=Stage2Config)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"name: expected a non-empty string, got {self.name!r}")
        for name, cls in (
            ("model", ModelConfig),
            ("data", DataConfig),
            ("loss", LossConfig),
            ("optim", OptimConfig),
            ("stage2", Stage2Config),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.stage2.enabled and self.model.pose_net != "two_layer":
            raise ConfigError(
                f"stage2.enabled: stage 2 trains the second layer, which a {self.model.pose_net!r} model lacks"
            )

    @property
    def stage2_length(self) -> int:
        """Frames of a stage-2 sequence: M (N - 1) + 1 (97 for the paper's M = 16, N = 7)."""
        return self.stage2.snippets * (self.data.snippet_length - 1) + 1

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict of builtins (what YAML, JSON and ``weights_only`` checkpoints hold)."""
        return dataclasses.asdict(self)
