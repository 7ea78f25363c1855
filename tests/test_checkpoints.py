"""Checkpoints: round trips, Lightning files, refusal of pickles that would run code, hashing."""

from __future__ import annotations

import os
from dataclasses import replace

import pytest
import torch

from ltmvo.checkpoints import (
    LIGHTNING_STAGE_KEY,
    CheckpointError,
    load_checkpoint,
    load_model,
    save_checkpoint,
    state_dict_hash,
)
from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel

CONFIG = experiment_preset("two_stage", "smoke")


@pytest.fixture(scope="module")
def model() -> VOModel:
    torch.manual_seed(0)
    return VOModel.from_config(CONFIG.model)


class _RunsCode:
    """Unpickling this calls ``os.mkdir(marker)``: the code a malicious checkpoint would run."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_round_trip_keeps_config_weights_stage_and_extra(tmp_path, model):
    extra = {"epoch": 3, "metrics": {"ate": torch.tensor(1.5)}, "note": "stage one", "ids": [1, 2], "none": None}
    path = save_checkpoint(tmp_path / "sub" / "model.pt", model, CONFIG, stage=2, extra=extra)
    loaded = load_checkpoint(path)
    assert loaded.config == CONFIG and loaded.stage == 2 and loaded.path == path
    assert loaded.extra["epoch"] == 3 and loaded.extra["note"] == "stage one" and loaded.extra["ids"] == [1, 2]
    assert torch.equal(loaded.extra["metrics"]["ate"], torch.tensor(1.5))
    assert loaded.state_dict.keys() == model.state_dict().keys()
    assert all(torch.equal(loaded.state_dict[k], v) for k, v in model.state_dict().items())
    assert [p.name for p in path.parent.iterdir()] == ["model.pt"]  # no temporary file left


def test_load_model_rebuilds_the_same_network(tmp_path, model):
    path = save_checkpoint(tmp_path / "m.pt", model, CONFIG, stage=1)
    rebuilt, config = load_model(path)
    assert config == CONFIG and not rebuilt.training
    assert state_dict_hash(rebuilt.state_dict()) == state_dict_hash(model.state_dict())
    frames = torch.rand(1, 3, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    model.eval()
    with torch.no_grad():
        a, b = model(frames), rebuilt(frames)
    assert torch.equal(a.poses["abs"], b.poses["abs"]) and torch.equal(a.disps[0], b.disps[0])


def test_overwriting_is_atomic_and_replaces_the_old_file(tmp_path, model):
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, CONFIG, stage=1)
    other = replace(CONFIG, name="second")
    save_checkpoint(path, model, other, stage=2)
    assert load_checkpoint(path).config.name == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]


def test_a_pickle_that_would_run_code_is_refused_and_the_code_never_runs(tmp_path):
    marker = tmp_path / "code_ran"
    path = tmp_path / "evil.pt"
    torch.save({"format": "ltmvo", "version": 1, "stage": 1, "payload": _RunsCode(str(marker))}, path)
    with pytest.raises(CheckpointError, match=r"evil\.pt: refused"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match=r"evil\.pt: refused"):
        load_model(path)
    assert not marker.exists()
    # the same object inside an otherwise valid Lightning-style checkpoint
    lightning = tmp_path / "last.ckpt"
    torch.save(
        {"state_dict": {}, "hyper_parameters": {"config": CONFIG.to_dict()}, "loops": _RunsCode(str(marker))}, lightning
    )
    with pytest.raises(CheckpointError, match=r"last\.ckpt: refused"):
        load_checkpoint(lightning)
    assert not marker.exists()


def test_extra_that_would_not_load_back_safely_is_refused_on_save(tmp_path, model):
    with pytest.raises(CheckpointError, match=r"extra\['bad'\]: a _RunsCode cannot be stored"):
        save_checkpoint(tmp_path / "m.pt", model, CONFIG, stage=1, extra={"bad": _RunsCode("x")})
    with pytest.raises(CheckpointError, match="stage: expected 1 or 2"):
        save_checkpoint(tmp_path / "m.pt", model, CONFIG, stage=3)
    assert not list(tmp_path.iterdir())


def test_lightning_checkpoints_of_ltmvo_systems_load(tmp_path, model):
    state = {f"model.{k}": v.clone() for k, v in model.state_dict().items()}
    state["other.weight"] = torch.zeros(2)  # something the system holds beside the model
    path = tmp_path / "epoch=0-step=1.ckpt"
    torch.save(
        {
            "epoch": 4,
            "global_step": 40,
            "state_dict": state,
            "hyper_parameters": {"config": CONFIG.to_dict()},
            LIGHTNING_STAGE_KEY: 2,
            "optimizer_states": [],
        },
        path,
    )
    loaded = load_checkpoint(path)
    assert loaded.stage == 2 and loaded.config == CONFIG and loaded.extra == {"epoch": 4, "global_step": 40}
    assert state_dict_hash(loaded.state_dict) == state_dict_hash(model.state_dict())
    rebuilt, _ = load_model(path)
    assert state_dict_hash(rebuilt.state_dict()) == state_dict_hash(model.state_dict())


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        ([1, 2, 3], "expected a checkpoint dict"),
        ({"weights": {}}, "neither an ltmvo checkpoint nor a Lightning checkpoint"),
        ({"format": "ltmvo", "version": 99, "stage": 1}, "format version 99"),
        ({"state_dict": {}, "hyper_parameters": {"lr": 1.0}}, r"without hyper_parameters\['config'\]"),
        ({"state_dict": {"net.w": torch.zeros(1)}, "hyper_parameters": {"config": {}}}, "no 'model.' entries"),
        (
            {"format": "ltmvo", "version": 1, "stage": 1, "config": {"loss": {"alpah": 1}}, "state_dict": {}},
            r"stored config is invalid: loss\.alpah",
        ),
    ],
)
def test_malformed_checkpoints_are_explained(tmp_path, payload, message):
    path = tmp_path / "x.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(path)


def test_missing_truncated_and_mismatched_files(tmp_path, model):
    with pytest.raises(CheckpointError, match="nope.pt: no such checkpoint file"):
        load_checkpoint(tmp_path / "nope.pt")
    path = save_checkpoint(tmp_path / "m.pt", model, CONFIG, stage=1)
    truncated = tmp_path / "cut.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt: a truncated or corrupt PyTorch checkpoint \(RuntimeError: "):
        load_checkpoint(truncated)
    # weights of another model under this config: load_model says they do not fit
    wider = replace(CONFIG, model=replace(CONFIG.model, hidden_channels=32, second_hidden_channels=32))
    save_checkpoint(tmp_path / "other.pt", VOModel.from_config(wider.model), CONFIG, stage=1)
    with pytest.raises(CheckpointError, match="other.pt: the weights do not fit the configured model"):
        load_model(tmp_path / "other.pt")


def test_state_dict_hash_sees_every_change_and_nothing_else():
    base = {"b.weight": torch.arange(6.0).reshape(2, 3), "a.bias": torch.zeros(3), "n": torch.tensor(7)}
    h = state_dict_hash(base)
    assert len(h) == 64 and h == state_dict_hash({k: base[k].clone() for k in reversed(list(base))})
    assert h == state_dict_hash({**base, "b.weight": base["b.weight"].t().contiguous().t()})  # layout is not content
    changed_value = {**base, "a.bias": torch.tensor([0.0, 0.0, 1e-7])}
    changed_dtype = {**base, "a.bias": torch.zeros(3, dtype=torch.float64)}
    changed_shape = {**base, "b.weight": base["b.weight"].reshape(3, 2)}
    renamed = {("c.weight" if k == "b.weight" else k): v for k, v in base.items()}
    others = [state_dict_hash(d) for d in (changed_value, changed_dtype, changed_shape, renamed)]
    assert len({h, *others}) == 5
    with pytest.raises(TypeError, match="state_dict\\['x'\\]"):
        state_dict_hash({"x": 1.0})
