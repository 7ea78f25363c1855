"""Recipes as users run them, at ``--preset smoke``: a video without ground truth, a run folder
refused and resumed, an error escaping a recipe, and ``--depth-init``."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from ltmvo.config import experiment_preset, save_config
from ltmvo.nn.resnet import ResNetEncoder
from recipes.experiment.pipeline import starting_model
from tests.helpers import ROOT, ran, run_recipe


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(lines) == 1, proc.stderr[-3000:]
    return lines[0]


def write_video(path: Path, frames: int = 40) -> Path:
    """A camera panning over a blurred random texture, MJPG in AVI."""
    texture = cv2.GaussianBlur((np.random.default_rng(0).random((64, 400, 3)) * 255).astype(np.uint8), (7, 7), 2)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (128, 64))
    for i in range(frames):
        writer.write(np.ascontiguousarray(texture[:, 2 * i : 2 * i + 128]))
    writer.release()
    return path


def test_a_video_without_ground_truth_trains_and_says_validation_is_skipped(tmp_path):
    video = write_video(tmp_path / "V.avi")
    out = tmp_path / "D"
    proc = ran(
        run_recipe(
            "baseline",
            "--preset",
            "smoke",
            "--data",
            "video",
            "--root",
            str(video),
            "--fov-deg",
            "90",
            "--out",
            str(out),
            "--quiet",
        )
    )
    assert "streaming validation skipped for video-V: no ground truth" in proc.stderr
    assert (out / "stage1.pt").is_file()
    data = yaml.safe_load((out / "config.yaml").read_text())["data"]
    assert (data["source"], data["root"]) == ("video", str(video.resolve()))
    assert "No test sequence has ground truth: trajectories only." in proc.stdout  # results.md, as written


# in the default run: the refusal and the resume of a run folder in-process
# (tests/recipes/experiment/test_run_folder.py, tests/training/test_resume.py)
@pytest.mark.slow
def test_a_run_folder_is_refused_then_resumed_from_its_newest_checkpoint(tmp_path):
    out = tmp_path / "run"
    ran(run_recipe("baseline", "--preset", "smoke", "--quiet", "--out", str(out)))
    first = (out / "stage1.pt").read_bytes()
    # a rerun without --resume or --overwrite: refused, nothing changed
    line = one_line_error(run_recipe("baseline", "--preset", "smoke", "--quiet", "--out", str(out)))
    assert f"--out {out} holds an earlier run" in line and (out / "stage1.pt").read_bytes() == first
    # other settings: refused naming them
    line = one_line_error(
        run_recipe(
            "baseline", "--preset", "smoke", "--quiet", "--out", str(out), "--resume", "--seed", "1", "--stride", "2"
        )
    )
    assert "optim.seed (0 there, 1 here)" in line and "data.stride (1 there, 2 here)" in line
    # interrupted after stage 1's last checkpoint: --resume continues it and says from where
    (out / "stage1.pt").unlink()
    (out / "trajectories" / "stale.txt").write_text("from another configuration\n")
    proc = ran(run_recipe("baseline", "--preset", "smoke", "--quiet", "--out", str(out), "--resume"))
    assert f"stage 1: resuming from {out / 'stage1' / 'checkpoints' / 'last.ckpt'}" in proc.stderr
    assert (out / "stage1.pt").is_file() and not (out / "trajectories" / "stale.txt").exists()
    written = proc.stdout.strip().splitlines()[-1]
    assert written.startswith(f"Written in {out}/:") and "stage1.pt" in written and "config.yaml" not in written


def test_an_error_inside_a_recipe_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "notes.pt").write_text("not a checkpoint\n")
    line = one_line_error(
        run_recipe(
            "baseline",
            "--preset",
            "smoke",
            "--quiet",
            "--out",
            str(tmp_path / "o"),
            "--init",
            str(tmp_path / "notes.pt"),
        )
    )
    assert "notes.pt" in line


def test_depth_init_loads_torchvision_weights_into_the_depth_encoder(tmp_path):
    torch.manual_seed(3)
    donor = ResNetEncoder(18)
    for tensor in donor.state_dict().values():
        if tensor.is_floating_point():
            tensor.normal_()
    state = {**donor.state_dict(), "fc.weight": torch.zeros(1000, 512), "fc.bias": torch.zeros(1000)}
    torch.save(state, tmp_path / "resnet18.pth")
    config = experiment_preset("baseline", "paper")  # width 1.0, the torchvision encoder's
    model = starting_model(replace(config, model=replace(config.model, depth_init=str(tmp_path / "resnet18.pth"))))
    loaded = model.depth_net.encoder.state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in donor.state_dict().items())
    fresh = starting_model(config)  # the same seed without the file: other encoder weights
    assert not torch.equal(fresh.depth_net.encoder.conv1.weight, loaded["conv1.weight"])
    assert all(
        torch.equal(a, b) for a, b in zip(fresh.pose_net.state_dict().values(), model.pose_net.state_dict().values())
    )


@pytest.mark.parametrize("form", ["script", "module"])
def test_both_ways_of_running_a_recipe_reach_its_main(form, tmp_path):
    target = [str(ROOT / "recipes" / "two_stage.py")] if form == "script" else ["-m", "recipes.two_stage"]
    proc = subprocess.run(
        [sys.executable, *target, "--preset", "smoke", "--print-config", "--optim.lr", "0.125"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert yaml.safe_load(proc.stdout)["optim"]["lr"] == 0.125


class _RunsCode:
    """Unpickling this calls ``os.mkdir(marker)``: what a crafted weight file would run."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


@pytest.mark.parametrize("flag", ["--init", "--pose-init", "--depth-init"])
def test_a_refused_starting_weight_file_leaves_no_run_folder_behind(flag, tmp_path):
    from ltmvo.errors import LtmvoError
    from recipes.experiment.cli import open_experiment, recipe_parser

    crafted = tmp_path / "crafted.pt"
    torch.save({"state_dict": _RunsCode(str(tmp_path / "ran"))}, crafted)
    out = tmp_path / "run"
    argv = ["--preset", "smoke", "--quiet", "--out", str(out), flag, str(crafted)]
    with pytest.raises(LtmvoError, match=rf"^{flag}.*crafted\.pt"):
        open_experiment(recipe_parser("t"), "baseline", argv)
    assert not out.exists() and not (tmp_path / "ran").exists()


def test_overwrite_refuses_an_init_from_the_run_it_would_replace(tmp_path):
    from ltmvo.checkpoints import save_checkpoint
    from ltmvo.nn.vo_model import VOModel
    from recipes.experiment.cli import open_experiment, recipe_parser
    from recipes.experiment.run_folder import RunFolderError

    out = tmp_path / "run"
    config = experiment_preset("baseline", "smoke")
    save_checkpoint(out / "stage1.pt", VOModel.from_config(config.model), config, stage=1)
    (out / "config.yaml").write_text("as the run left it\n")
    argv = ["--preset", "smoke", "--quiet", "--out", str(out), "--overwrite", "--init", str(out / "stage1.pt")]
    with pytest.raises(RunFolderError, match=r"--init .*stage1\.pt: it is part of the run in --out"):
        open_experiment(recipe_parser("t"), "baseline", argv)
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "stage1.pt"]
    assert (out / "config.yaml").read_text() == "as the run left it\n"
    # the run's own config.yaml as --config is read before anything is removed: replaced, not refused
    save_config(out / "config.yaml", config)
    argv = ["--config", str(out / "config.yaml"), "--quiet", "--out", str(out), "--overwrite"]
    _, _, _, run = open_experiment(recipe_parser("t"), "baseline", argv)
    run.release()
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "data_selection.yaml"]


def test_evaluate_into_a_training_run_is_refused_even_with_overwrite_and_keeps_it(tmp_path, capsys):
    from ltmvo.checkpoints import save_checkpoint
    from ltmvo.nn.vo_model import VOModel
    from recipes import evaluate
    from recipes.experiment.run_folder import RunFolderError

    config = experiment_preset("baseline", "smoke")
    run = tmp_path / "run"
    checkpoint = save_checkpoint(run / "stage1.pt", VOModel.from_config(config.model), config, stage=1)
    (run / "config.yaml").write_text("as the run left it\n")
    (run / "metrics.json").write_text('{"09": 1}\n')
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    argv = ["--checkpoint", str(checkpoint), "--preset", "smoke", "--quiet", "--out", str(run), "--overwrite"]
    with pytest.raises(RunFolderError, match=r"holds a training run \(config\.yaml, stage1\.pt\); the evaluation"):
        evaluate.main(argv)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    evaluate.main([*argv[:-3], "--out", str(tmp_path / "eval")])
    assert "| Method |" in capsys.readouterr().out
    written = sorted(p.name for p in (tmp_path / "eval").iterdir())
    assert written == ["metrics.json", "plots", "results.md", "trajectories"]
