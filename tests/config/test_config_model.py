"""ModelConfig and SizePreset: round trips, validation, presets."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.config import SIZE_PRESETS, ConfigError, ModelConfig, SizePreset, size_preset

model_configs = st.builds(
    ModelConfig,
    pose_net=st.sampled_from(["baseline", "one_layer", "two_layer"]),
    channel_scale=st.floats(0.01, 2.0),
    use_memory=st.booleans(),
    use_pose_features=st.booleans(),
    use_depth_features=st.booleans(),
    memory_query=st.sampled_from(["prev_second_layer", "current_first_layer"]),
    memory_capacity=st.integers(1, 200),
    kernel_size=st.sampled_from([1, 3, 5]),
    depth_layers=st.sampled_from([18, 34]),
)


@given(model_configs)
def test_model_config_round_trips_through_asdict(cfg):
    assert ModelConfig(**dataclasses.asdict(cfg)) == cfg


@pytest.mark.parametrize("name", sorted(SIZE_PRESETS))
def test_size_presets_round_trip_and_fit_the_networks(name):
    preset = size_preset(name)
    assert SizePreset(**dataclasses.asdict(preset)) == preset
    assert preset.height % 32 == 0 and preset.width % 32 == 0


def test_paper_preset_and_ordering():
    assert size_preset("paper") == SizePreset(192, 640, 1.0)
    tiny, smoke = size_preset("tiny"), size_preset("smoke")
    assert tiny.height * tiny.width < 192 * 640 and tiny.channel_scale < 1.0
    assert smoke.height * smoke.width <= tiny.height * tiny.width
    assert smoke.channel_scale <= tiny.channel_scale


def test_defaults_are_the_design_sizes():
    cfg = ModelConfig()
    assert (cfg.pose_net, cfg.reduce_channels, cfg.hidden_channels, cfg.fusion_channels, cfg.kernel_size) == (
        "two_layer",
        256,
        256,
        256,
        3,
    )
    assert cfg.memory_capacity == 7 and cfg.depth_layers == 18


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("pose_net", "three_layer"),
        ("memory_query", "h_t"),
        ("depth_layers", 50),
        ("channel_scale", 0.0),
        ("depth_channel_scale", -0.25),
        ("memory_capacity", 0),
        ("kernel_size", 4),
        ("use_memory", "yes"),
    ],
)
def test_bad_model_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        ModelConfig(**{field: value})


def test_query_of_previous_second_layer_needs_equal_hidden_sizes():
    with pytest.raises(ConfigError, match="second_hidden_channels"):
        ModelConfig(second_hidden_channels=128)
    assert ModelConfig(second_hidden_channels=128, memory_query="current_first_layer").second_hidden_channels == 128


def test_configs_are_frozen_and_presets_checked():
    with pytest.raises(dataclasses.FrozenInstanceError):
        ModelConfig().channel_scale = 2.0  # type: ignore[misc]
    with pytest.raises(ConfigError, match="height"):
        SizePreset(100, 640, 1.0)
    with pytest.raises(ConfigError, match="paper"):
        size_preset("huge")
