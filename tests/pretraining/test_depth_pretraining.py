"""Pretraining the depth net on primitive scenes: training lowers the held-out error, checkpoints
load into the model's depth net, the cache is reused, and ``--depth-init`` reaches stage 1."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
import yaml

import ltmvo.pretraining.depth_train as depth_module
from ltmvo.config import ConfigError, ModelConfig, experiment_preset
from ltmvo.losses.scale_invariant import scale_invariant_log_loss
from ltmvo.nn.depth_net import DepthNet
from ltmvo.nn.vo_model import VOModel
from ltmvo.nn.weights import WeightsError, read_weights
from ltmvo.pretraining import (
    PROCEDURAL,
    PrimitiveScenes,
    cached_pretrained_depth,
    load_depth_init,
    pretrain_depth_net,
    resolve_depth_init,
    save_pretrained_depth,
)
from ltmvo.pretraining.depth_train import held_out_abs_rel
from recipes.experiment import pipeline
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.run_folder import open_run
from tests.helpers import models_stage1_trains

SMOKE = experiment_preset("baseline", "smoke")  # 64 x 64, width 0.0625


def test_a_few_dozen_steps_fit_the_depth_of_the_scenes_better_than_a_constant_depth():
    trained_on = PrimitiveScenes(64, 64, augment=False, length=8)  # the bank the training draws from
    torch.manual_seed(0)
    before, constant = held_out_abs_rel(DepthNet(18, 0.0625), trained_on, count=8)
    result = pretrain_depth_net(0.0625, 64, 64, steps=150, batch=8, bank=8, lr=3e-3, progress=False)
    after, _ = held_out_abs_rel(result.model, trained_on, count=8)
    assert after < 0.8 * min(before, constant), (before, after, constant)
    held_out = PrimitiveScenes(64, 64, split="held_out", augment=False)
    assert result.constant_abs_rel == pytest.approx(held_out_abs_rel(DepthNet(18, 0.0625), held_out)[1])


def test_the_scale_invariant_loss_ignores_scale_at_lambda_one_and_is_the_log_error_at_zero():
    depth = torch.rand(2, 1, 5, 7) + 0.5
    target = torch.rand(2, 1, 5, 7) + 0.5
    valid = torch.rand(2, 1, 5, 7) > 0.3
    assert float(scale_invariant_log_loss(depth, target, valid, 1.0)) == pytest.approx(
        float(scale_invariant_log_loss(4 * depth, target, valid, 1.0)), abs=1e-6
    )
    log_error = torch.stack([((d.log() - t.log())[v] ** 2).mean() for d, t, v in zip(depth, target, valid)]).mean()
    assert float(scale_invariant_log_loss(depth, target, valid, 0.0)) == pytest.approx(float(log_error), rel=1e-5)
    assert float(scale_invariant_log_loss(target, target, valid)) == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="no valid pixel"):
        scale_invariant_log_loss(depth, target, torch.zeros_like(valid))


def _saved(path, scale: float = 0.0625, seed: int = 0) -> DepthNet:
    torch.manual_seed(seed)
    net = DepthNet(18, scale)
    save_pretrained_depth(path, net, {"preset": "smoke", "channel_scale": scale, "held_out_abs_rel": 0.2})
    return net


def test_a_checkpoint_loads_the_whole_depth_net_and_names_another_size(tmp_path):
    source = _saved(tmp_path / "d.pt", seed=3)
    assert read_weights(tmp_path / "d.pt")["format"] == depth_module.DEPTH_FORMAT  # weights_only=True
    model = VOModel.from_config(SMOKE.model)
    metadata = load_depth_init(model, tmp_path / "d.pt")
    assert metadata["held_out_abs_rel"] == 0.2
    assert all(torch.equal(v, source.state_dict()[k]) for k, v in model.depth_net.state_dict().items())
    _saved(tmp_path / "wide.pt", scale=0.25)
    with pytest.raises(WeightsError, match=r"wide\.pt.*channel scale 0.25"):
        load_depth_init(VOModel.from_config(SMOKE.model), tmp_path / "wide.pt")


def test_cache_trains_once_per_setting(tmp_path, monkeypatch):
    calls, real = [], depth_module.pretrain_depth_net

    def counted(*args, **kwargs):
        calls.append(kwargs["steps"])
        return real(*args, **{**kwargs, "bank": 4})

    monkeypatch.setattr(depth_module, "pretrain_depth_net", counted)
    monkeypatch.setattr(depth_module, "HELD_OUT_IMAGES", 2)
    options = {"cache_dir": tmp_path, "batch": 2, "bank": 4, "progress": False}
    first = cached_pretrained_depth("smoke", 0.0625, steps=2, **options)
    stamp = first.stat().st_mtime_ns
    assert cached_pretrained_depth("smoke", 0.0625, steps=2, **options) == first and calls == [2]
    assert first.stat().st_mtime_ns == stamp
    other = cached_pretrained_depth("smoke", 0.0625, steps=3, **options)
    assert other != first and calls == [2, 3] and read_weights(other)["steps"] == 3
    load_depth_init(VOModel.from_config(SMOKE.model), first)


def test_procedural_resolves_to_the_cache_at_the_preset_size_and_the_depth_nets_scale(tmp_path, monkeypatch):
    asked = []
    monkeypatch.setattr(
        depth_module,
        "cached_pretrained_depth",
        lambda preset, scale, *, depth_layers=18, cache_dir=None, progress=True: (
            asked.append((preset, scale)) or tmp_path / "d.pt"
        ),
    )
    config = experiment_preset("two_stage", "tiny")
    model = replace(config.model, depth_init=PROCEDURAL)
    assert resolve_depth_init(model, 64, 128) == str(tmp_path / "d.pt")
    assert asked == [("tiny", model.depth_net_channel_scale)]
    assert resolve_depth_init(ModelConfig(depth_init="/a/file.pt"), 64, 128) == "/a/file.pt"
    assert resolve_depth_init(ModelConfig(), 64, 128) is None
    with pytest.raises(ConfigError, match="model.depth_init: 'procedural'.*got 96x160"):
        resolve_depth_init(ModelConfig(depth_init=PROCEDURAL), 96, 160)


def test_depth_init_option_is_recorded_and_loaded_by_stage1(tmp_path, monkeypatch):
    source = _saved(tmp_path / "d.pt", seed=5)
    argv = ["--preset", "smoke", "--out", str(tmp_path / "run"), "--depth-init", str(tmp_path / "d.pt")]
    args, _ = parse_recipe_args(recipe_parser("test"), "baseline", argv)
    config = args.config
    assert config.model.depth_init == str((tmp_path / "d.pt").resolve())
    run = open_run(args.out, config, resume=False, overwrite=False)
    assert yaml.safe_load((run.path / "config.yaml").read_text())["model"]["depth_init"] == config.model.depth_init
    trained = models_stage1_trains(monkeypatch)
    pipeline.run_stage1(config, [], [], run.path, args.trainer)
    state = trained[0].depth_net.state_dict()
    assert all(torch.equal(v, source.state_dict()[k]) for k, v in state.items())
    none, _ = parse_recipe_args(recipe_parser("test"), "baseline", [*argv[:4], "--depth-init", "none"])
    assert none.config.model.depth_init is None


def test_the_recipe_writes_a_checkpoint_that_starts_the_depth_net(tmp_path, capsys):
    from recipes import pretrain_depth_net

    out = tmp_path / "depth.pt"
    argv = ["--preset", "smoke", "--steps", "3", "--batch", "2", "--bank", "4", "--out", str(out), "--quiet"]
    pretrain_depth_net.main([*argv, "--threads", "1"])
    printed = capsys.readouterr().out
    assert "held-out Abs Rel" in printed and "constant depth" in printed and str(out) in printed
    metadata = read_weights(out)
    assert metadata["preset"] == "smoke" and metadata["steps"] == 3 and metadata["bank"] == 4
    assert metadata["channel_scale"] == SMOKE.model.depth_net_channel_scale
    load_depth_init(VOModel.from_config(SMOKE.model), out)
