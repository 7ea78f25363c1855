"""Exported streaming steps: ONNX (onnxruntime) and TorchScript give StreamingVO's poses; the CLI's errors."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.agent import StreamingVO
from ltmvo.checkpoints import save_checkpoint
from ltmvo.config import ExperimentConfig, experiment_preset
from ltmvo.export import eager_runner, load_runner
from ltmvo.export.cli import main
from ltmvo.export.formats import ExportError
from ltmvo.export.steps import build_step, initial_value, masked_memory_readout
from ltmvo.nn.memory import memory_readout
from ltmvo.nn.pose_net import PairPoseNet
from ltmvo.nn.vo_model import VOModel
from tests.helpers import ROOT

# the smoke preset's three variants, and the two-layer net with the residual second layer of the
# tiny preset (one more state tensor, reset at each re-anchoring)
VARIANTS = ("baseline", "one_layer", "two_layer", "two_layer_residual")
# the second layer's ablations: steps without the anchor frame, without DEnc, without the memory
ABLATIONS = ("no_pose_features", "no_depth_features", "no_memory")
FRAMES = 20
TOLERANCE = 1e-4
# a random net's 6-vectors are of order 1e-5 .. 1e-3, not far above the tolerance; the pose heads are
# scaled so that they reach this size, where 1e-4 tells a wrong step from a right one
POSE_SIZE = 0.3
# the recurrent states of a random net are of order 1e-3: compared relative to their size
STATE_TOLERANCE = {"rtol": 1e-4, "atol": 1e-8}


def _need_onnx() -> None:
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        if os.environ.get("CI") == "true":
            raise
        pytest.skip(
            "onnx and onnxruntime are not installed (pip install -e '.[export]'; CI installs them with .[test])"
        )


def _config(variant: str) -> ExperimentConfig:
    if variant == "two_layer_residual":
        config = experiment_preset("two_layer", "smoke")
        return replace(config, model=replace(config.model, second_layer_residual=True))
    return experiment_preset(variant, "smoke")


def _model(variant: str) -> tuple[VOModel, ExperimentConfig]:
    config = _config(variant)
    torch.manual_seed(0)
    model = VOModel.from_config(config.model).eval()
    net = model.pose_net
    if isinstance(net, PairPoseNet):
        heads = {"rel_vec": net.head[-1]}
    else:
        heads = {"rel_vec": net.first.head.fc}
        if net.second is not None:
            heads["abs_vec"] = net.second.head.fc
    with torch.no_grad():
        snippet = _frames(config.data.snippet_length, config.data.height, config.data.width, seed=5)
        poses = model(snippet[None]).poses
        for key, head in heads.items():  # each head's output is linear in its last layer's weights
            gain = POSE_SIZE / float(poses[key].abs().max())
            head.weight.mul_(gain)
            head.bias.mul_(gain)
    return model, config


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, object]:
    folder = tmp_path_factory.mktemp("checkpoints")
    paths = {}
    for variant in VARIANTS:
        model, config = _model(variant)
        paths[variant] = save_checkpoint(folder / f"{variant}.pt", model, config, stage=1)
    return paths


def _frames(n: int, height: int, width: int, seed: int = 0) -> torch.Tensor:
    """``[n, 3, height, width]`` in [0, 1]."""
    # smooth images drifting sideways, so that consecutive frames look alike as in a video
    g = torch.Generator().manual_seed(seed)
    base = torch.nn.functional.avg_pool2d(torch.rand(1, 3, height + 8, width + 4 * n, generator=g), 5, 1, 2)
    return torch.stack([base[0, :, 4 : 4 + height, 2 * t : 2 * t + width] for t in range(n)]).clamp(0, 1)


def _stream(runner, frames) -> np.ndarray:
    runner.reset(frames[0])
    return np.stack([runner.act(f) for f in frames[1:]])


def _reference(checkpoint) -> tuple[np.ndarray, torch.Tensor]:
    agent = StreamingVO.from_checkpoint(checkpoint)
    frames = _frames(FRAMES + 1, *agent.image_size)
    return _stream(agent, frames), frames


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_exported_step_matches_streaming_vo_over_20_frames(checkpoints, tmp_path, variant, fmt):
    if fmt == "onnx":
        _need_onnx()
    out = tmp_path / f"step.{fmt}"
    assert main([str(checkpoints[variant]), "--format", fmt, "--out", str(out)]) == 0
    expected, frames = _reference(checkpoints[variant])
    assert np.abs(expected).max() > 300 * TOLERANCE  # the poses are far larger than the tolerance
    got = _stream(load_runner(out), frames)
    assert got.shape == (FRAMES, 6)
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOLERANCE)


def test_onnx_graph_takes_and_returns_the_state_explicitly(checkpoints, tmp_path):
    _need_onnx()
    import onnxruntime

    out = tmp_path / "two_layer.onnx"
    assert main([str(checkpoints["two_layer"]), "--format", "onnx", "--out", str(out)]) == 0
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    state = ["first_h", "first_c", "second_h", "second_c", "memory", "memory_mask"]
    assert [i.name for i in session.get_inputs()] == ["frame", "previous", "anchor", "anchor_depth_features", *state]
    outputs = ["rel_vec", "abs_vec", "depth_features", *(f"{s}_next" for s in state)]
    assert [o.name for o in session.get_outputs()] == outputs
    shapes = {i.name: i.shape for i in session.get_inputs()}
    capacity = experiment_preset("two_layer", "smoke").model.memory_capacity
    assert shapes["frame"] == [1, 3, 64, 64] and shapes["memory_mask"] == [1, capacity]


@pytest.mark.parametrize("variant", [*VARIANTS, *ABLATIONS])
def test_eager_runner_matches_streaming_vo_on_observations_of_another_size(variant):
    model, config = _model(variant)
    agent = StreamingVO.from_model_and_config(model, config)
    runner = eager_runner(model, image_size=agent.image_size, snippet_length=config.data.snippet_length)
    # uint8 observations larger than the model's input: both resize them the same way
    images = (_frames(FRAMES + 1, 80, 96, seed=1).permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8)
    observations = [{"image": image} for image in images]
    expected = _stream(agent, observations)
    np.testing.assert_allclose(_stream(runner, observations), expected, rtol=0, atol=TOLERANCE)
    assert np.allclose(runner.run(observations), agent.run(observations), atol=TOLERANCE)


def test_two_layer_runner_reanchors_as_the_agent(checkpoints):
    agent = StreamingVO.from_checkpoint(checkpoints["two_layer"])
    model, config = _model("two_layer")
    runner = eager_runner(model, image_size=agent.image_size, snippet_length=config.data.snippet_length)
    frames = _frames(FRAMES + 1, *agent.image_size)
    agent.reset(frames[0])
    runner.reset(frames[0])
    for frame in frames[1:]:
        agent.act(frame)
        runner.act(frame)
        assert runner.frames_since_anchor == agent.frames_seen - 1 - agent.anchor


@pytest.mark.parametrize("variant", ["two_layer", "two_layer_residual"])
def test_two_layer_step_carries_the_pose_nets_state(variant):
    """The step's state tensors are RecurrentPoseNet.step's, with the memory right-aligned in its slots."""
    model, config = _model(variant)
    n, (height, width) = config.data.snippet_length, (config.data.height, config.data.width)
    step = build_step(model, (height, width))
    net = model.pose_net
    capacity = net.second.memory_capacity
    frames = _frames(FRAMES + 1, height, width)[:, None]  # each [1, 3, H, W]
    specs = {s.name: s.to_dict() for s in step.state}
    with torch.no_grad():
        depth = step.depth_encoder(frames[0])[-1]
        state = net.init_state(frames[0], depth)
        x = {"previous": frames[0], "anchor": frames[0], "anchor_depth_features": depth}
        x.update({name: torch.from_numpy(initial_value(spec)) for name, spec in specs.items()})
        for frame in frames[1:]:
            out, state = net.step(frame, state, step.depth_encoder(frame)[-1], matrices=False)
            got = dict(zip(step.outputs, step(*(frame if k == "frame" else x[k] for k in step.inputs))))
            torch.testing.assert_close(got["abs_vec"], out["abs_vec"], rtol=0, atol=1e-5)
            torch.testing.assert_close(got["rel_vec"], out["rel_vec"], rtol=0, atol=1e-5)
            for name, value in [("first", state.first), ("second", state.second.lstm)]:
                torch.testing.assert_close(got[f"{name}_h_next"], value[0], **STATE_TOLERANCE)
                torch.testing.assert_close(got[f"{name}_c_next"], value[1], **STATE_TOLERANCE)
            filled = len(state.second.memory)
            assert got["memory_mask_next"][0].tolist() == [0.0] * (capacity - filled) + [1.0] * filled
            slots = got["memory_next"][:, capacity - filled :]
            torch.testing.assert_close(slots, state.second.memory.stacked(), **STATE_TOLERANCE)
            assert ("chain" in specs) == net.second.residual
            if net.second.residual:
                torch.testing.assert_close(got["chain_next"], state.second.chain, **STATE_TOLERANCE)
            x.update({name: got[f"{name}_next"] for name in specs}, previous=frame)
            if state.t == n - 1:
                state = net.reanchor(state)
                x.update(anchor=frame, anchor_depth_features=got["depth_features"])
                reset = {k: torch.from_numpy(initial_value(v)) for k, v in specs.items() if v["on_reanchor"] == "reset"}
                x.update(reset)


@given(filled=st.integers(1, 7), seed=st.integers(0, 2**16), temperature=st.sampled_from([0.5, 1.0, 2.0]))
def test_masked_readout_equals_the_readout_over_the_filled_slots(filled, seed, temperature):
    g = torch.Generator().manual_seed(seed)
    capacity = 7
    slots = torch.randn(1, capacity, 4, 2, 3, generator=g)
    slots[:, : capacity - filled] = torch.randn(1, capacity - filled, 4, 2, 3, generator=g) * 10  # ignored
    mask = torch.tensor([[0.0] * (capacity - filled) + [1.0] * filled])
    query = torch.randn(1, 4, 2, 3, generator=g)
    expected, _ = memory_readout(query, slots[:, capacity - filled :], temperature=temperature)
    got = masked_memory_readout(query, slots, mask, temperature)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)


def test_cli_refuses_a_file_that_is_not_a_vo_checkpoint(tmp_path, capsys):
    bad = tmp_path / "weights.pt"
    torch.save({"conv.weight": torch.zeros(2)}, bad)
    out = tmp_path / "step.onnx"
    with pytest.raises(SystemExit) as exit_:
        main([str(bad), "--format", "onnx", "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "CKPT" in err[0] and str(bad) in err[0]
    assert not out.exists()


def test_cli_refuses_an_unknown_format(checkpoints, tmp_path, capsys):
    out = tmp_path / "step.tflite"
    with pytest.raises(SystemExit) as exit_:
        main([str(checkpoints["baseline"]), "--format", "tflite", "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--format" in err[0] and "tflite" in err[0]
    assert not out.exists()


@pytest.mark.parametrize("where", ["below_a_file", "a_folder", "a_name_too_long", "proc"])
def test_cli_refuses_an_unwritable_out(checkpoints, tmp_path, capsys, where):
    (tmp_path / "file").write_text("not a folder")
    out = {
        "below_a_file": tmp_path / "file" / "step.pt",
        "a_folder": tmp_path,
        "a_name_too_long": tmp_path / ("n" * 300 + ".onnx"),
        "proc": Path("/proc/ltmvo_step.pt"),
    }[where]
    with pytest.raises(SystemExit) as exit_:
        main([str(checkpoints["baseline"]), "--format", "torchscript", "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and str(out) in err[0]
    assert (tmp_path / "file").read_text() == "not a folder"


def test_load_runner_refuses_a_file_that_is_no_exported_step(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00not a model")
    with pytest.raises(ExportError, match="junk.onnx"):
        load_runner(junk)


def test_load_runner_names_a_training_checkpoint_with_an_export_error(checkpoints):
    with pytest.raises(ExportError, match="not a TorchScript step"):
        load_runner(checkpoints["baseline"])


def test_the_module_runs_as_a_command(checkpoints, tmp_path):
    out = tmp_path / "deploy" / "step.pt"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "ltmvo.export",
            str(checkpoints["one_layer"]),
            "--format",
            "torchscript",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert str(out) in done.stdout and out.is_file()
    assert load_runner(out).signature["variant"] == "one_layer"


def _readme_block(heading: str, language: str) -> str:
    """The first ``language`` code block of the README's section ``heading``."""
    text = (ROOT / "README.md").read_text()
    section = text.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return section.split(f"```{language}\n", 1)[1].split("\n```", 1)[0]


@pytest.fixture(scope="module")
def shipped_onnx(tmp_path_factory) -> Path:
    _need_onnx()
    out = tmp_path_factory.mktemp("shipped") / "vo_step.onnx"
    assert main(["--format", "onnx", "--out", str(out)]) == 0
    return out


def test_cli_exports_the_shipped_model_without_a_checkpoint(shipped_onnx):
    from ltmvo.shipped import SHIPPED_CHECKPOINT

    runner, reference = load_runner(shipped_onnx), StreamingVO.from_checkpoint(SHIPPED_CHECKPOINT)
    assert runner.image_size == reference.image_size
    frames = _frames(FRAMES + 1, *reference.image_size)
    np.testing.assert_allclose(_stream(runner, frames), _stream(reference, frames), atol=TOLERANCE)


def test_outputs_are_named_for_what_they_hold(shipped_onnx):
    import onnxruntime

    session = onnxruntime.InferenceSession(str(shipped_onnx), providers=["CPUExecutionProvider"])
    outputs = {o.name: o.shape for o in session.get_outputs()}
    assert "depth" not in outputs
    # DEnc's deepest feature map (128 channels at H/32 x W/32), not a depth map at the image size
    assert outputs["depth_features"] == [1, 128, 64 // 32, 128 // 32]


def test_readme_onnxruntime_loop_gives_the_runners_poses(shipped_onnx, tmp_path, monkeypatch, capsys):
    import cv2

    texture = cv2.GaussianBlur((np.random.default_rng(0).random((96, 400, 3)) * 255).astype(np.uint8), (7, 7), 2)
    writer = cv2.VideoWriter(str(tmp_path / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (160, 96))
    for i in range(FRAMES):  # more than two windows of the shipped model (snippet length 7)
        writer.write(np.ascontiguousarray(texture[:, 3 * i : 3 * i + 160]))
    writer.release()
    (tmp_path / "vo_step.onnx").write_bytes(shipped_onnx.read_bytes())
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    exec(compile(_readme_block("Export for deployment", "python"), "README.md", "exec"), namespace)
    assert f"{FRAMES - 1} relative poses" in capsys.readouterr().out
    capture, decoded = cv2.VideoCapture("clip.mp4"), []
    while (read := capture.read())[0]:
        decoded.append(cv2.cvtColor(read[1], cv2.COLOR_BGR2RGB))
    expected = load_runner("vo_step.onnx").run(decoded)
    assert len(decoded) == FRAMES
    np.testing.assert_allclose(np.stack(namespace["relative"]), expected, atol=1e-6)
    assert not np.allclose(expected, np.eye(4))  # the poses are not trivially the identity
