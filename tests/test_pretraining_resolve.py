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
        resolve_pose_init(ModelConfig(width=0.125, pose_init=PROCEDURAL), 96, 160)
