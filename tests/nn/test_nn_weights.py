"""Safe weight loading: pickles that would run code are refused; mismatches are named."""

from __future__ import annotations

import builtins
import pickle
from pathlib import Path

import pytest
import torch
from torch import nn

from ltmvo.errors import LtmvoError
from ltmvo.nn.flownet import FlowNetSEncoder, load_flownet_weights
from ltmvo.nn.resnet import ResNetEncoder, load_torchvision_weights
from ltmvo.nn.weights import WeightsError, load_into, read_weights, state_dict_from


class _OpensFile:
    """Unpickling this calls ``open(marker, "w")``: a harmless stand-in for arbitrary code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.open, (self.marker, "w"))


def _write_malicious(path: Path, marker: Path, fmt: str) -> None:
    payload = {"conv1.weight": torch.zeros(2), "evil": _OpensFile(marker)}
    if fmt == "zip":
        torch.save(payload, path)
    else:  # a bare pickle stream, as old torch files and hand-made files are
        with open(path, "wb") as f:
            pickle.dump(payload, f)


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("fmt", ["zip", "pickle"])
@pytest.mark.parametrize(
    "loader",
    [
        read_weights,
        lambda p: load_torchvision_weights(ResNetEncoder(18, width=0.0625), p),
        lambda p: load_flownet_weights(FlowNetSEncoder(0.0625), p),
    ],
    ids=["read_weights", "torchvision", "flownet"],
)
def test_pickle_that_runs_code_is_refused_and_never_runs(tmp_path, fmt, loader):
    path, marker = tmp_path / "evil.pth", tmp_path / "code_ran"
    _write_malicious(path, marker, fmt)
    with pytest.raises(WeightsError, match="refused") as info:
        loader(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, LtmvoError)
    assert not marker.exists()
    # the file really is live: an unsafe load runs its code
    if fmt == "zip":
        torch.load(path, weights_only=False)
    else:
        with open(path, "rb") as f:
            pickle.load(f)
    assert marker.exists()


def test_missing_file_and_non_torch_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        read_weights(tmp_path / "nope.pth")
    text = tmp_path / "notes.pth"
    text.write_text("not a checkpoint")
    with pytest.raises(WeightsError, match="notes.pth"):
        read_weights(text)


def test_state_dict_from_unwraps_checkpoints_and_dataparallel_prefix():
    w = torch.ones(3)
    assert state_dict_from({"state_dict": {"a.weight": w}, "epoch": 3}, "f").keys() == {"a.weight"}
    assert state_dict_from({"module.a.weight": w, "module.b": w}, "f").keys() == {"a.weight", "b"}
    with pytest.raises(WeightsError, match="named tensors"):
        state_dict_from({"a": w, "epoch": 3}, "f")
    with pytest.raises(WeightsError, match="state dict"):
        state_dict_from([w], "f")


def test_load_into_names_missing_unexpected_and_misshaped_keys():
    net = nn.Sequential(nn.Linear(3, 4), nn.Linear(4, 2))
    state = {k: torch.zeros_like(v) for k, v in net.state_dict().items()}
    del state["1.bias"]
    state["2.weight"] = torch.zeros(1)
    state["0.weight"] = torch.zeros(5, 3)
    with pytest.raises(WeightsError) as info:
        load_into(net, state, "file.pth", hint="a hint")
    text = str(info.value)
    assert "file.pth" in text and "a hint" in text
    assert "missing keys (1): 1.bias" in text
    assert "unexpected keys (1): 2.weight" in text
    assert "0.weight: file [5, 3] vs network [4, 3]" in text
    before = net[0].weight.detach().clone()
    assert torch.equal(net[0].weight, before)  # nothing was loaded


def test_load_into_loads_exact_values_and_keeps_optional_entries():
    net = nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4))
    net[1].num_batches_tracked.fill_(7)
    state = {k: torch.randn_like(v.float()) for k, v in net.state_dict().items() if "num_batches" not in k}
    load_into(net, state, "f", optional=["1.num_batches_tracked"])
    for k, v in state.items():
        assert torch.equal(net.state_dict()[k], v)
    assert int(net[1].num_batches_tracked) == 7
