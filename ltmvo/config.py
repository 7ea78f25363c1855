"""Configuration as frozen dataclasses: plain values only, so ``Cls(**dataclasses.asdict(cfg)) == cfg``.

The networks a :class:`ModelConfig` describes are built where they live:
:func:`ltmvo.nn.pose_net.build_pose_net` and :func:`ltmvo.nn.depth_net.build_depth_net`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ltmvo.errors import LtmvoError

__all__ = ["ConfigError", "ModelConfig", "SizePreset", "SIZE_PRESETS", "size_preset"]

Variant = Literal["baseline", "one_layer", "two_layer"]
MemoryQuery = Literal["prev_second_layer", "current_first_layer"]


class ConfigError(LtmvoError, ValueError):
    """A configuration value is out of its allowed set or range."""


def _choice(name: str, value: object, allowed: tuple[object, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name}: expected one of {list(allowed)}, got {value!r}")


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{name}: expected > 0, got {value!r}")


@dataclass(frozen=True)
class ModelConfig:
    """The pose and depth networks (Zou et al., Sec. 3.2; sizes the paper omits per design.md).

    Channel counts are at width 1.0; every network multiplies them by ``width``.

    Attributes:
        variant: ``"baseline"`` (pair pose net), ``"one_layer"`` or ``"two_layer"`` ConvLSTM.
        width: channel multiplier of all networks (1.0: FlowNet-S, ResNet-18, Monodepth2 decoder).
        use_memory: two-layer only: read the memory (False: "w/o memory buffer", M_t = H_t).
        use_pose_features: two-layer only: fuse PEnc(I_0, I_t) ("w/o pose features" when False).
        use_depth_features: two-layer only: fuse DEnc(I_0), DEnc(I_t) ("w/o depth features").
        memory_query: q of the readout: previous second-layer hidden state or current H_t.
        memory_capacity: memory slots (the snippet length).
        memory_temperature: softmax temperature of the readout (1.0: plain softmax of cosines).
        reduce_channels: 1x1 reduction of PEnc before layer 1 (also the baseline head's channels).
        hidden_channels: layer-1 ConvLSTM hidden channels.
        second_hidden_channels: layer-2 ConvLSTM hidden channels.
        fusion_channels: output of layer 2's 3x3 fusion conv.
        kernel_size: ConvLSTM kernels.
        depth_layers: ResNet depth of the depth encoder (18 or 34).
    """

    variant: Variant = "two_layer"
    width: float = 1.0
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
    depth_layers: int = 18

    def __post_init__(self) -> None:
        _choice("variant", self.variant, ("baseline", "one_layer", "two_layer"))
        _choice("memory_query", self.memory_query, ("prev_second_layer", "current_first_layer"))
        _choice("depth_layers", self.depth_layers, (18, 34))
        for name in ("use_memory", "use_pose_features", "use_depth_features"):
            _choice(name, getattr(self, name), (True, False))
        for name in ("width", "memory_temperature", "memory_capacity", "reduce_channels", "hidden_channels",
                     "second_hidden_channels", "fusion_channels"):  # fmt: skip
            _positive(name, getattr(self, name))
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ConfigError(f"kernel_size: expected an odd positive integer, got {self.kernel_size!r}")
        if (
            self.variant == "two_layer"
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
    """Input size and network width that go together.

    Attributes:
        height: image height in pixels (a multiple of 32, for the depth decoder).
        width: image width in pixels (a multiple of 32).
        width_multiplier: :attr:`ModelConfig.width` for this size.
    """

    height: int
    width: int
    width_multiplier: float

    def __post_init__(self) -> None:
        for name in ("height", "width"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 32 or value % 32:
                raise ConfigError(f"{name}: expected a positive multiple of 32, got {value!r}")
        _positive("width_multiplier", self.width_multiplier)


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
