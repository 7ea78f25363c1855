"""predict --rerun FILE.rrd: a Rerun recording read back with rerun's own reader; without rerun-sdk
the flag says how to install it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ltmvo.checkpoints import save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.evaluation.trajectory import read_trajectory
from ltmvo.nn.vo_model import VOModel
from recipes.experiment.cli import run_main
from recipes.predict import main
from tests.helpers import ROOT


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    config = experiment_preset("two_stage", "smoke")
    return save_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "smoke.pt", VOModel.from_config(config.model), config, stage=2
    )


def test_the_recording_holds_each_frame_its_depth_and_pose_and_both_paths(checkpoint, tmp_path, capsys):
    pytest.importorskip("rerun", reason="rerun-sdk is not installed (pip install -e '.[viz]')")
    from recipes.experiment.rerun_log import entity_frames

    out, recording = tmp_path / "pred", tmp_path / "run.rrd"
    argv = ["--quiet", "--checkpoint", str(checkpoint), "--data", "synthetic", "--preset", "smoke"]
    run_main(lambda: main([*argv, "--out", str(out), "--rerun", str(recording)]))
    assert str(recording) in capsys.readouterr().out  # named among the files written
    (trajectory,) = (out / "trajectories").glob("*[0-9].txt")
    poses = read_trajectory(trajectory, fmt="kitti")[0].shape[0]
    seq = f"/world/{trajectory.stem}"
    frames = entity_frames(recording)
    for entity in ("camera", "camera/image/rgb", "camera/image/depth"):
        assert frames[f"{seq}/{entity}"] == set(range(poses)), entity  # one a frame, every frame
    for static in ("camera/image", "trajectory", "ground_truth"):  # the pinhole (frustum), both paths
        assert frames[f"{seq}/{static}"] == set(), static
    assert not list(tmp_path.glob(".*.partial"))  # moved into place


def test_without_rerun_sdk_the_flag_says_how_to_install_it(checkpoint, tmp_path):
    # a process where "import rerun" fails, whether or not rerun-sdk is installed here
    code = (
        "import sys; sys.modules['rerun'] = None; sys.argv[0] = 'predict.py'\n"
        "from recipes.experiment.cli import run_main\nfrom recipes.predict import main\n"
        f"run_main(lambda: main(['--data', 'synthetic', '--out', {str(tmp_path / 'p')!r}, '--rerun', 'x.rrd']))"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "predict.py: error: --rerun: needs the package rerun-sdk (pip install 'ltmvo[viz]' (rerun-sdk))"
    ]
    assert not (tmp_path / "p").exists()  # refused before anything is written
