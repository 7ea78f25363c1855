"""Pretraining FlowNet-S on flying shapes: training lowers the EPE, checkpoints load into PEnc, the
cache is reused, the recipe writes a loadable file, and ``--pose-init`` reaches stage 1."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import yaml

import ltmvo.pretraining.train as train_module
from ltmvo.config import experiment_preset
from ltmvo.nn.flownet import FlowNetSEncoder, load_flownet_weights
from ltmvo.nn.flownet_decoder import FlowNetS, flownets_state_dict, load_flownets_weights
from ltmvo.nn.vo_model import VOModel
from ltmvo.nn.weights import WeightsError, read_weights
from ltmvo.pretraining import FlyingShapes, cached_pretrained_encoder, held_out_epe, load_pose_init, pretrain_flownet
from ltmvo.pretraining.checkpoint import checkpoint_metadata, save_pretrained
from recipes.experiment import pipeline
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.run_folder import open_run
from tests.helpers import ROOT, models_stage1_trains

SMOKE = experiment_preset("baseline", "smoke")  # 64 x 64, width 0.0625


def test_a_few_dozen_steps_lower_the_epe():
    held_out = FlyingShapes(64, 64, seed=0, split="held_out")
    torch.manual_seed(0)
    before, zero = held_out_epe(FlowNetS.of_width(0.0625), held_out, count=16)
    result = pretrain_flownet(0.0625, 64, 64, steps=40, batch=4, held_out=16, progress=False)
    assert result.zero_flow_epe == pytest.approx(zero)
    # from FlowNet's random initialisation (flows of several pixels) down towards the zero flow
    assert result.held_out_epe < 0.7 * before, (before, result.held_out_epe, zero)


def pretrained_file(path: Path, width: float = 0.0625, seed: int = 0) -> FlowNetS:
    torch.manual_seed(seed)
    model = FlowNetS.of_width(width)
    save_pretrained(path, model, {"preset": "smoke", "width": width, "steps": 0, "held_out_epe": 1.5})
    return model


def test_checkpoint_is_flownetpytorch_layout_with_plain_metadata(tmp_path):
    model = pretrained_file(tmp_path / "p.pt")
    data = read_weights(tmp_path / "p.pt")  # weights_only=True
    assert data["arch"] == "flownets" and data["div_flow"] == 20.0 and data["width"] == 0.0625
    assert set(data["state_dict"]) == set(flownets_state_dict(model))
    assert checkpoint_metadata(tmp_path / "p.pt")["held_out_epe"] == 1.5
    encoder, whole = FlowNetSEncoder(0.0625), FlowNetS.of_width(0.0625)
    load_flownet_weights(encoder, tmp_path / "p.pt")
    load_flownets_weights(whole, tmp_path / "p.pt")
    assert all(torch.equal(v, model.encoder.state_dict()[k]) for k, v in encoder.state_dict().items())
    assert all(torch.equal(v, flownets_state_dict(model)[k]) for k, v in flownets_state_dict(whole).items())


@pytest.mark.parametrize("variant", ["baseline", "two_stage"])
def test_pose_init_loads_into_the_model(tmp_path, variant):
    source = pretrained_file(tmp_path / "p.pt")
    model = VOModel.from_config(experiment_preset(variant, "smoke").model)
    depth_before = {k: v.clone() for k, v in model.depth_net.state_dict().items()}
    assert load_pose_init(model, tmp_path / "p.pt")["preset"] == "smoke"
    for name, value in model.pose_net.encoder.state_dict().items():
        assert torch.equal(value, source.encoder.state_dict()[name]), name
    assert all(torch.equal(v, depth_before[k]) for k, v in model.depth_net.state_dict().items())


def test_pose_init_of_another_width_names_the_file_and_widths(tmp_path):
    pretrained_file(tmp_path / "tiny.pt", width=0.125)
    model = VOModel.from_config(SMOKE.model)
    with pytest.raises(WeightsError, match=r"tiny\.pt.*width 0\.125.*width 0\.0625"):
        load_pose_init(model, tmp_path / "tiny.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_pose_init(model, tmp_path / "missing.pt")


def test_cache_trains_once_per_setting(tmp_path, monkeypatch):
    calls = []
    real = train_module.pretrain_flownet

    def counted(*args, **kwargs):
        calls.append(kwargs["steps"])
        return real(*args, **{**kwargs, "held_out": 2})

    monkeypatch.setattr(train_module, "pretrain_flownet", counted)
    first = cached_pretrained_encoder("smoke", steps=2, seed=0, cache_dir=tmp_path, batch=2, progress=False)
    stamp = first.stat().st_mtime_ns
    again = cached_pretrained_encoder("smoke", steps=2, seed=0, cache_dir=tmp_path, batch=2, progress=False)
    assert again == first and again.stat().st_mtime_ns == stamp and calls == [2]
    other = cached_pretrained_encoder("smoke", steps=3, seed=0, cache_dir=tmp_path, batch=2, progress=False)
    assert other != first and calls == [2, 3]
    assert checkpoint_metadata(other)["steps"] == 3
    load_pose_init(VOModel.from_config(SMOKE.model), first)


def _counted_pretraining(monkeypatch, pause: float = 0.0) -> list[int]:
    """The steps of every pretraining from now on (two held-out pairs each, ``pause`` s longer)."""
    calls, real = [], train_module.pretrain_flownet

    def counted(*args, **kwargs):
        calls.append(kwargs["steps"])
        time.sleep(pause)
        return real(*args, **{**kwargs, "held_out": 2})

    monkeypatch.setattr(train_module, "pretrain_flownet", counted)
    return calls


def test_a_truncated_cache_file_is_moved_aside_and_trained_again_with_a_warning(tmp_path, monkeypatch):
    calls = _counted_pretraining(monkeypatch)
    path = cached_pretrained_encoder("smoke", steps=2, seed=0, cache_dir=tmp_path, batch=2, progress=False)
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) // 2])
    with pytest.warns(UserWarning, match=rf"{path.name}: the cached pretraining checkpoint cannot be read"):
        again = cached_pretrained_encoder("smoke", steps=2, seed=0, cache_dir=tmp_path, batch=2, progress=False)
    assert again == path and calls == [2, 2]
    load_pose_init(VOModel.from_config(SMOKE.model), again)
    (aside,) = tmp_path.glob(f"{path.name}.broken-*")
    assert aside.read_bytes() == whole[: len(whole) // 2]


def test_two_fills_of_one_setting_at_once_train_once(tmp_path, monkeypatch):
    calls = _counted_pretraining(monkeypatch, pause=1.0)
    with ThreadPoolExecutor(2) as pool:  # each opens the lock file itself: flock keeps them apart
        paths = list(
            pool.map(
                lambda _: cached_pretrained_encoder("smoke", steps=2, cache_dir=tmp_path, batch=2, progress=False),
                range(2),
            )
        )
    assert paths[0] == paths[1] and calls == [2]
    load_pose_init(VOModel.from_config(SMOKE.model), paths[0])


def test_recipe_writes_a_loadable_checkpoint(tmp_path):
    out = tmp_path / "enc.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "pretrain_pose_encoder.py"),
            "--preset",
            "smoke",
            "--steps",
            "3",
            "--batch",
            "2",
            "--out",
            str(out),
            "--quiet",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "held-out EPE" in proc.stdout and "zero flow" in proc.stdout
    metadata = checkpoint_metadata(out)
    assert metadata["preset"] == "smoke" and metadata["steps"] == 3 and metadata["width"] == 0.0625
    load_pose_init(VOModel.from_config(SMOKE.model), out)


def test_pose_init_option_is_recorded_and_loaded_by_stage1(tmp_path, monkeypatch):
    source = pretrained_file(tmp_path / "p.pt", seed=3)
    argv = ["--preset", "smoke", "--out", str(tmp_path / "run"), "--pose-init", str(tmp_path / "p.pt")]
    args, _ = parse_recipe_args(recipe_parser("test"), "baseline", argv)
    config = args.config
    assert config.model.pose_init == str((tmp_path / "p.pt").resolve())
    run = open_run(args.out, config, resume=False, overwrite=False)
    assert yaml.safe_load((run.path / "config.yaml").read_text())["model"]["pose_init"] == config.model.pose_init
    assert VOModel.from_config(config.model)  # building the networks reads no file

    trained = models_stage1_trains(monkeypatch)
    pipeline.run_stage1(config, [], [], run.path, args.trainer)
    encoder = trained[0].pose_net.encoder
    assert all(torch.equal(v, source.encoder.state_dict()[k]) for k, v in encoder.state_dict().items())

    trained.clear()
    pipeline.run_stage1(replace(config, model=replace(config.model, pose_init=None)), [], [], run.path, args.trainer)
    assert not torch.equal(trained[0].pose_net.encoder.conv1[0].weight, source.encoder.conv1[0].weight)


def test_pose_init_option_must_be_a_file(tmp_path, capsys):
    with pytest.raises(SystemExit):
        parse_recipe_args(recipe_parser("test"), "baseline", ["--pose-init", str(tmp_path / "none.pt")])
    assert "--pose-init" in capsys.readouterr().err
