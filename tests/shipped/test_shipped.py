"""ltmvo.shipped: the packaged checkpoint, its provenance, and predict's use of it by default."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

import ltmvo.shipped as shipped
from envs.evaluate import evaluate_agent
from envs.sources import synthetic_split
from envs.sources.base import Resized, Strided
from ltmvo.agent import StreamingVO
from ltmvo.checkpoints import load_checkpoint, load_model, save_checkpoint, settings_hash, state_dict_hash
from ltmvo.config import experiment_preset
from ltmvo.errors import CheckpointError
from ltmvo.evaluation.trajectory import read_trajectory
from ltmvo.nn.vo_model import VOModel
from ltmvo.shipped.build import build_shipped
from ltmvo.shipped.build import main as build_main
from recipes.experiment.cli import run_main
from recipes.experiment.data import SYNTHETIC_NATIVE
from recipes.predict import main as predict_main
from tests.recipes.test_predict import K_TEXT, N, inputs  # noqa: F401 (a fixture)

HOW = {"command": "python recipes/two_stage.py", "commit": "0123456789abcdef", "wall_time_s": 12.4, "machine": "m"}


@pytest.fixture
def trained(tmp_path):
    torch.manual_seed(3)
    config = experiment_preset("two_stage", "smoke")
    return save_checkpoint(tmp_path / "trained.pt", VOModel.from_config(config.model), config, stage=2)


def test_the_shipped_file_holds_float16_weights_that_load_into_the_float32_model(trained, tmp_path):
    checkpoint, record_path = build_shipped(trained, tmp_path / "ship", **HOW)
    stored = load_checkpoint(checkpoint).state_dict
    floats = [v for v in stored.values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    model, config = load_model(checkpoint)
    original, _ = load_model(trained)
    assert config == load_checkpoint(trained).config
    for name, value in model.state_dict().items():
        assert value.dtype == original.state_dict()[name].dtype
        torch.testing.assert_close(value, original.state_dict()[name], rtol=1e-3, atol=1e-4)
    record = json.loads(record_path.read_text())
    assert record["sha256"] == state_dict_hash(stored) != record["source_sha256"]
    assert record["source_sha256"] == state_dict_hash(load_checkpoint(trained).state_dict)
    assert {k: record[k] for k in HOW} == {**HOW, "wall_time_s": 12}
    # the conversion is deterministic: a second build writes the same weights
    again, _ = build_shipped(trained, tmp_path / "again", **HOW)
    assert state_dict_hash(load_checkpoint(again).state_dict) == record["sha256"]


def test_the_record_keeps_each_sequences_scores_and_blind_estimates(trained, tmp_path):
    metrics = {
        "seq": {
            "ate_m": 2.0,
            "t_rel_percent": 9.0,
            "r_rel_deg_per_m": 0.1,
            "motion_correlation": {"rotation": 0.9, "translation": 0.8},
            "still_camera_ate_m": 20.0,
            "straight_line": {"ate_m": 3.0, "t_rel_percent": 30.0},
            "depth": {"abs_rel": 0.2, "a1": 0.7, "rmse": 4.0, "constant_depth": {"abs_rel": 0.5, "a1": 0.3}},
            "geometric_baseline": {"ate_m": 1.0},
        }
    }
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(metrics))
    out = tmp_path / "ship"
    build_main([str(trained), "--out-dir", str(out), "--metrics", str(path), *_flags(HOW)])
    record = json.loads((out / "tiny_two_stage.json").read_text())
    assert record["metrics"]["seq"]["depth"] == {"abs_rel": 0.2, "a1": 0.7}
    assert record["metrics"]["seq"]["motion_correlation"] == {"rotation": 0.9, "translation": 0.8}
    assert record["blind"]["seq"]["still_camera_ate_m"] == 20.0
    assert record["blind"]["seq"]["straight_line"] == {"ate_m": 3.0, "t_rel_percent": 30.0}
    assert record["blind"]["seq"]["constant_depth"] == {"abs_rel": 0.5, "a1": 0.3}


def _flags(how: dict) -> list[str]:
    return [item for key, value in how.items() for item in (f"--{key.replace('_', '-')}", str(value))]


def test_weights_that_are_not_the_recorded_ones_are_refused(trained, tmp_path, monkeypatch):
    checkpoint, record_path = build_shipped(trained, tmp_path, **HOW)
    monkeypatch.setattr(shipped, "SHIPPED_CHECKPOINT", checkpoint)
    monkeypatch.setattr(shipped, "SHIPPED_PROVENANCE", record_path)
    assert shipped.shipped_checkpoint() == checkpoint
    record = json.loads(record_path.read_text())
    record_path.write_text(json.dumps({**record, "sha256": "0" * 64}))
    with pytest.raises(CheckpointError, match="not the ones"):
        shipped.shipped_checkpoint()
    record_path.write_text("{not json")
    with pytest.raises(CheckpointError, match="line 1"):
        shipped.provenance()
    monkeypatch.setattr(shipped, "SHIPPED_PROVENANCE", tmp_path / "missing.json")
    with pytest.raises(CheckpointError, match="missing"):
        shipped.shipped_checkpoint()


@pytest.mark.parametrize("section, field, value", [("model", "second_layer_residual", True), ("data", "stride", 7)])
def test_a_changed_stored_setting_is_refused_as_the_weights_are(trained, tmp_path, monkeypatch, section, field, value):
    checkpoint, record_path = build_shipped(trained, tmp_path, **HOW)
    monkeypatch.setattr(shipped, "SHIPPED_CHECKPOINT", checkpoint)
    monkeypatch.setattr(shipped, "SHIPPED_PROVENANCE", record_path)
    loaded = load_checkpoint(checkpoint)
    part = replace(getattr(loaded.config, section), **{field: value})
    model, _ = load_model(checkpoint)
    save_checkpoint(checkpoint, model.half(), replace(loaded.config, **{section: part}), stage=loaded.stage)
    assert state_dict_hash(load_checkpoint(checkpoint).state_dict) == json.loads(record_path.read_text())["sha256"]
    with pytest.raises(CheckpointError, match="its settings"):
        shipped.shipped_checkpoint()


def test_the_packaged_record_pins_the_packaged_settings():
    loaded = load_checkpoint(shipped.SHIPPED_CHECKPOINT)
    assert shipped.provenance()["settings_sha256"] == settings_hash(loaded.config, loaded.stage)
    assert shipped.shipped_checkpoint() == shipped.SHIPPED_CHECKPOINT


def test_the_packaged_checkpoint_reproduces_its_recorded_scores():
    """The record scores the weights it ships: streaming them again gives its ATE on a test sequence."""
    path, record = shipped.shipped_checkpoint(), shipped.provenance()
    for key in ("command", "commit", "machine", "wall_time_s", "metrics", "blind"):
        assert record[key], key
    model, config = load_model(path)
    assert config.data.height == 64 and config.data.width == 128
    # as the recipes build it: rendered at the native size, every stride-th frame, resized
    native, stride = synthetic_split().test[0].source(*SYNTHETIC_NATIVE), config.data.stride
    source = Resized(
        Strided(native, stride, name=f"{native.name}-every{stride}"), config.data.height, config.data.width
    )
    name = source.name
    assert name in record["metrics"] and name in record["blind"]
    _, _, scores = evaluate_agent(StreamingVO.from_model_and_config(model, config), source)
    assert scores["ate_m"] == pytest.approx(record["metrics"][name]["ate_m"], rel=1e-6)
    assert scores["ate_m"] < record["blind"][name]["still_camera_ate_m"]


def test_predict_runs_the_shipped_model_when_no_checkpoint_is_given(inputs, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "pred"
    run_main(
        lambda: predict_main(["--data", "video", "--root", str(inputs["video"]), "--K", K_TEXT, "--out", str(out)])
    )
    err = capsys.readouterr().err
    assert "the shipped model" in err
    # real frames without --stride: the stride their image motion fits, said on stderr
    stride = int(err.split("--stride not given: stride ")[1].split(" (")[0])
    name = f"video-{inputs['video'].stem}" + ("" if stride == 1 else f"-every{stride}")
    poses, _ = read_trajectory(out / "trajectories" / f"{name}.txt")
    assert poses.shape == (len(range(0, N, stride)), 4, 4) and np.isfinite(poses).all()


def _scores(ate: float, **extra) -> dict:
    return {"ate_m": ate, "t_rel_percent": 5.0, "straight_line": {"ate_m": 3 * ate}, **extra}


def test_rescoring_replaces_the_scores_with_several_files_and_keeps_the_provenance(trained, tmp_path, capsys):
    out = tmp_path / "ship"
    synthetic = tmp_path / "synthetic.json"
    synthetic.write_text(json.dumps({"seq": _scores(2.0)}))
    build_main([str(trained), "--out-dir", str(out), "--metrics", str(synthetic), *_flags(HOW)])
    before = json.loads((out / "tiny_two_stage.json").read_text())
    real = tmp_path / "real.json"
    metric = {"path_length_ratio": 0.9, "per_frame_scale_error": 0.14, "scale": 46.0}
    real.write_text(json.dumps({"kitti-00": _scores(2.5, metric_scale=metric)}))
    build_main(["--rescore", "--out-dir", str(out), "--metrics", str(synthetic), "--evaluated-with", "evaluate",
                "--metrics", str(real), "--evaluated-with", "predict --test 00"])  # fmt: skip
    after = json.loads((out / "tiny_two_stage.json").read_text())
    assert {k: v for k, v in after.items() if k not in ("metrics", "blind", "evaluated_with")} == {
        k: v for k, v in before.items() if k not in ("metrics", "blind")
    }
    assert after["metrics"]["seq"] == before["metrics"]["seq"] == {"ate_m": 2.0, "t_rel_percent": 5.0}
    assert after["metrics"]["kitti-00"]["metric_scale"] == {"path_length_ratio": 0.9, "per_frame_scale_error": 0.14}
    assert after["blind"]["kitti-00"]["straight_line"] == {"ate_m": 7.5}
    assert after["evaluated_with"] == ["evaluate", "predict --test 00"]
    assert str(out / "tiny_two_stage.json") in capsys.readouterr().out


def test_rescoring_refuses_a_record_of_other_weights_and_a_sequence_given_twice(trained, tmp_path, capsys):
    out = tmp_path / "ship"
    checkpoint, record_path = build_shipped(trained, out, **HOW)
    metrics = tmp_path / "m.json"
    metrics.write_text(json.dumps({"seq": _scores(1.0)}))
    record_path.write_text(json.dumps({**json.loads(record_path.read_text()), "sha256": "0" * 64}))
    text = record_path.read_text()
    with pytest.raises(SystemExit) as caught:
        build_main(["--rescore", "--out-dir", str(out), "--metrics", str(metrics)])
    assert caught.value.code == 2 and "does not describe the weights" in capsys.readouterr().err
    assert record_path.read_text() == text  # nothing lost
    for argv, message in (
        (["--metrics", str(metrics), "--metrics", str(metrics)], "'seq' is in an earlier file too"),
        (["--metrics", str(metrics), "--evaluated-with", "a", "--evaluated-with", "b"], "one per --metrics (1), got 2"),
        ([], "takes --metrics"),
    ):
        with pytest.raises(SystemExit) as caught:
            build_main(["--rescore", "--out-dir", str(out), *argv])
        assert caught.value.code == 2 and message in capsys.readouterr().err
