"""ModelConfig.pose_init = "procedural": the cached pretraining at the config's size preset."""

from __future__ import annotations

from dataclasses import replace

import pytest

import ltmvo.pretraining.train as train_module
from ltmvo.config import ConfigError, ModelConfig, experiment_preset
from ltmvo.pretraining import PROCEDURAL, resolve_pose_init


@pytest.mark.parametrize("size", ["tiny", "smoke", "paper"])
def test_procedural_resolves_to_the_cached_pretraining_of_the_size_preset(size, tmp_path, monkeypatch):
    asked = []

    def cached(preset, *, cache_dir=None, progress=True):
        asked.append((preset, cache_dir))
        return tmp_path / f"{preset}.pt"

    monkeypatch.setattr(train_module, "cached_pretrained_encoder", cached)
    config = experiment_preset("two_stage", size)
    model = replace(config.model, pose_init=PROCEDURAL)
    path = resolve_pose_init(model, config.data.height, config.data.width, cache_dir=tmp_path)
    assert path == str(tmp_path / f"{size}.pt") and asked == [(size, tmp_path)]


def test_a_path_or_none_is_returned_as_is(monkeypatch):
    monkeypatch.setattr(train_module, "cached_pretrained_encoder", lambda *a, **k: pytest.fail("no pretraining"))
    assert resolve_pose_init(ModelConfig(pose_init="/some/file.pt"), 64, 128) == "/some/file.pt"
    assert resolve_pose_init(ModelConfig(), 64, 128) is None


def test_procedural_at_a_size_of_no_preset_names_the_sizes():
    with pytest.raises(ConfigError, match="model.pose_init: 'procedural'.*got 96x160, width 0.125"):
        resolve_pose_init(ModelConfig(channel_scale=0.125, pose_init=PROCEDURAL), 96, 160)


@pytest.mark.parametrize("field", ["pose_init", "depth_init"])
def test_the_tiny_preset_starts_every_variant_from_the_procedural_pretraining(field):
    from ltmvo.config import VARIANTS, without_deviations

    for variant in VARIANTS:
        assert getattr(experiment_preset(variant, "tiny").model, field) == PROCEDURAL
        assert getattr(experiment_preset(variant, "paper").model, field) is None
        assert getattr(experiment_preset(variant, "smoke").model, field) is None
    assert getattr(without_deviations(experiment_preset("two_stage", "tiny")).model, field) is None


@pytest.mark.parametrize(("value", "expected"), [("procedural", PROCEDURAL), ("none", None), ("None", None)])
def test_the_pose_init_option_takes_procedural_and_none(value, expected):
    from recipes.experiment.cli import parse_recipe_args, recipe_parser

    args, _ = parse_recipe_args(recipe_parser("test"), "two_stage", ["--pose-init", value])
    assert args.config.model.pose_init == expected


def test_stage1_starts_from_the_resolved_procedural_checkpoint(tmp_path, monkeypatch):
    import torch

    from ltmvo.nn.flownet_decoder import FlowNetS
    from ltmvo.pretraining.checkpoint import save_pretrained
    from recipes.experiment.pipeline import starting_model

    torch.manual_seed(5)
    source = FlowNetS.of_width(0.0625)
    save_pretrained(tmp_path / "smoke.pt", source, {"preset": "smoke", "width": 0.0625, "steps": 0})
    asked = []
    monkeypatch.setattr(
        train_module,
        "cached_pretrained_encoder",
        lambda preset, **kwargs: asked.append((preset, kwargs["progress"])) or tmp_path / f"{preset}.pt",
    )
    config = experiment_preset("two_stage", "smoke")
    config = replace(config, model=replace(config.model, pose_init=PROCEDURAL))
    model = starting_model(config)
    starting_model(config, quiet=True)  # --quiet: the pretraining runs without its bar
    assert asked == [("smoke", True), ("smoke", False)]
    state = model.pose_net.encoder.state_dict()
    assert all(torch.equal(v, source.encoder.state_dict()[k]) for k, v in state.items())
