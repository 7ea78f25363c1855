"""Bad files passed as checkpoints or weights: one CheckpointError naming the file, never a KeyError.

Text, images, empty and random files; weights holding NaN or inf (a diverged run), refused at
load with the first bad tensor named, for the training checkpoints, Lightning files, the
torchvision/FlowNet weight loaders and the pretraining checkpoints.
"""

from __future__ import annotations

import math
import os
import tempfile

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ltmvo.checkpoints import LIGHTNING_STAGE_KEY, load_checkpoint, load_model, save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.errors import CheckpointError, LtmvoError, MissingFileError
from ltmvo.nn.flownet import FlowNetSEncoder, load_flownet_weights
from ltmvo.nn.flownet_decoder import FlowNetS
from ltmvo.nn.vo_model import VOModel
from ltmvo.nn.weights import WeightsError, check_finite, read_weights, state_dict_from
from ltmvo.pretraining.checkpoint import load_pose_init, save_pretrained

CONFIG = experiment_preset("two_stage", "smoke")
SMOKE = experiment_preset("baseline", "smoke")  # pose encoder width 0.0625


@pytest.fixture(scope="module")
def model() -> VOModel:
    torch.manual_seed(0)
    return VOModel.from_config(CONFIG.model)


def _loaders():
    encoder = FlowNetSEncoder(0.0625)
    return {
        "load_checkpoint": load_checkpoint,
        "load_model": load_model,
        "read_weights": read_weights,
        "load_flownet_weights": lambda p: load_flownet_weights(encoder, p),
        "load_pose_init": lambda p: load_pose_init(VOModel.from_config(SMOKE.model), p),
    }


def _png_bytes() -> bytes:
    return cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()


@pytest.mark.parametrize("loader", list(_loaders()))
@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"hello world\nthis is a text file\n", "not a PyTorch checkpoint"),
        (b"epoch,loss\n0,1.5\n", "not a PyTorch checkpoint"),
        (b"", r"not a PyTorch checkpoint \(the file is empty\)"),
        ("png", "not a PyTorch checkpoint"),
        (b"\x00" * 64, "not a PyTorch checkpoint"),
        (b"PK\x03\x04 not really a zip", r"a truncated or corrupt PyTorch checkpoint \(RuntimeError"),
    ],
    ids=["text", "csv", "empty", "png", "zeros", "zip-header"],
)
def test_a_file_that_is_no_checkpoint_is_one_checkpoint_error_naming_it(tmp_path, loader, content, message) -> None:
    path = tmp_path / "notes.pt"
    path.write_bytes(_png_bytes() if content == "png" else content)
    with pytest.raises(CheckpointError, match=message) as info:
        _loaders()[loader](path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and "\n" not in text and isinstance(info.value, LtmvoError)


@settings(max_examples=40)
@given(st.binary(max_size=300))
def test_any_bytes_give_a_checkpoint_error_or_load(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "x.pt")
        with open(path, "wb") as handle:
            handle.write(data)
        try:
            read_weights(path)
        except CheckpointError as error:
            assert str(error).startswith(f"{path}: ") and "\n" not in str(error)


def test_a_missing_weights_file_is_an_ltmvo_error_and_a_file_not_found_error(tmp_path) -> None:
    for loader in ("read_weights", "load_flownet_weights", "load_pose_init"):
        with pytest.raises(MissingFileError, match=r"nope\.pt: weights file not found") as info:
            _loaders()[loader](tmp_path / "nope.pt")
        assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, LtmvoError)


def _poisoned(model: VOModel, names: list[str], value: float) -> dict[str, torch.Tensor]:
    state = {k: v.clone() for k, v in model.state_dict().items()}
    for name in names:
        state[name].view(-1)[min(3, state[name].numel() - 1)] = value
    return state


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_checkpoint_with_non_finite_weights_is_refused_naming_the_first_bad_tensor(tmp_path, model, value) -> None:
    floating = [k for k, v in model.state_dict().items() if v.is_floating_point()]
    first, later = floating[len(floating) // 3], floating[-1]
    poisoned = VOModel.from_config(CONFIG.model)
    poisoned.load_state_dict(_poisoned(model, [later, first], value))
    path = save_checkpoint(tmp_path / "diverged.pt", poisoned, CONFIG, stage=1)
    kind = "1 NaN and 0 infinite" if math.isnan(value) else "0 NaN and 1 infinite"
    for loader in (load_checkpoint, load_model):
        with pytest.raises(
            CheckpointError, match=rf"diverged\.pt: tensor '{first}' \[.*\] holds {kind} values"
        ) as info:
            loader(path)
        assert later not in str(info.value)
    # the same weights, finite, load
    clean = save_checkpoint(tmp_path / "clean.pt", model, CONFIG, stage=1)
    assert load_checkpoint(clean).state_dict.keys() == model.state_dict().keys()


def test_a_lightning_checkpoint_with_nan_model_weights_is_refused(tmp_path, model) -> None:
    name = next(k for k, v in model.state_dict().items() if v.is_floating_point())
    state = {f"model.{k}": v for k, v in _poisoned(model, [name], math.nan).items()}
    path = tmp_path / "last.ckpt"
    torch.save({"state_dict": state, "hyper_parameters": {"config": CONFIG.to_dict()}, LIGHTNING_STAGE_KEY: 1}, path)
    with pytest.raises(CheckpointError, match=rf"last\.ckpt: tensor '{name}' .* holds 1 NaN"):
        load_checkpoint(path)
    # a NaN outside the model (e.g. another module of the training system) is not the model's
    clean = {f"model.{k}": v for k, v in model.state_dict().items()}
    clean["loss_scale.history"] = torch.tensor([math.nan])
    torch.save({"state_dict": clean, "hyper_parameters": {"config": CONFIG.to_dict()}}, path)
    assert load_checkpoint(path).stage == 1


def test_nan_weights_in_pretraining_and_flownet_files_are_refused(tmp_path) -> None:
    torch.manual_seed(0)
    source = FlowNetS.of_width(0.0625)
    save_pretrained(tmp_path / "p.pt", source, {"preset": "smoke", "width": 0.0625})
    load_pose_init(VOModel.from_config(SMOKE.model), tmp_path / "p.pt")  # finite: loads
    with torch.no_grad():
        source.encoder.conv1[0].bias[0] = math.nan
    save_pretrained(tmp_path / "p.pt", source, {"preset": "smoke", "width": 0.0625})
    with pytest.raises(WeightsError, match=r"p\.pt: tensor 'conv1\.0\.bias' \[4\] holds 1 NaN"):
        load_pose_init(VOModel.from_config(SMOKE.model), tmp_path / "p.pt")
    with pytest.raises(WeightsError, match=r"p\.pt: tensor 'conv1\.0\.bias'"):
        load_flownet_weights(FlowNetSEncoder(0.0625), tmp_path / "p.pt")


def test_check_finite_ignores_integer_tensors_and_names_the_first_bad_one() -> None:
    check_finite({"count": torch.tensor([2**62]), "w": torch.ones(3)}, "f.pt")
    state = {"a": torch.ones(2), "b": torch.tensor([1.0, math.inf]), "c": torch.tensor([math.nan])}
    with pytest.raises(WeightsError, match=r"f\.pt: tensor 'b' \[2\] holds 0 NaN and 1 infinite values"):
        check_finite(state, "f.pt")
    with pytest.raises(WeightsError, match="tensor 'c'"):
        state_dict_from({"state_dict": {"c": torch.tensor([math.nan], dtype=torch.float16)}}, "f.pt")
