"""The recipes end to end, as users type them, at ``--preset smoke`` on tiny synthetic data.

Each recipe runs in a subprocess (as ``python recipes/X.py``) and must write every file the
recipes promise, with well-formed contents.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from ltmvo.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.evaluation.trajectory import read_trajectory
from ltmvo.nn.vo_model import VOModel
from recipes.experiment.pipeline import initial_model
from tests import helpers
from tests.helpers import ran


def run_recipe(name: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return helpers.run_recipe(name, *args, threads=2, timeout=timeout)


def assert_run_folder(out: Path, method: str, sequences: list[str], *, stages: tuple[str, ...]) -> dict:
    """Every file a recipe writes, well formed; returns metrics.json."""
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["name"].startswith(method)
    metrics = json.loads((out / "metrics.json").read_text())
    assert sorted(metrics) == sorted(sequences)
    table = (out / "results.md").read_text()
    assert table.startswith("| Method |") and "geometric_baseline" in table and method in table
    assert "Single-view depth" in table and "| Abs Rel |" in table  # synthetic sources have exact depth
    for seq in sequences:
        entry = metrics[seq]
        for key in ("ate_m", "t_rel_percent", "r_rel_deg_per_m", "snippet_ate"):
            assert math.isfinite(entry[key]), (seq, key, entry[key])
        assert "geometric_baseline" in entry
        assert entry["depth"]["abs_rel"] >= 0 and 0 <= entry["depth"]["a1"] <= 1
        est, _ = read_trajectory(out / "trajectories" / f"{seq}.txt", fmt="kitti")
        gt, _ = read_trajectory(out / "trajectories" / f"{seq}_gt.txt", fmt="kitti")
        lines = (out / "trajectories" / f"{seq}.txt").read_text().splitlines()
        assert all(len(line.split()) == 12 for line in lines)
        assert len(lines) == len(est) == len(gt)
        np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-9)  # trajectories start at the first camera
        plot = cv2.imread(str(out / "plots" / f"{seq}.png"))
        assert plot is not None and plot.shape[0] > 100
    assert cv2.imread(str(out / "plots" / "losses.png")) is not None
    for stage in stages:
        assert (out / stage / "checkpoints" / "last.ckpt").is_file()
        assert list((out / stage / "logs").glob("**/metrics.csv"))
    return metrics


@pytest.fixture
def two_stage_run(smoke_two_stage) -> Path:
    return smoke_two_stage.out


def test_two_stage_writes_every_output(two_stage_run):
    metrics = assert_run_folder(two_stage_run, "two_stage", ["synthetic-009"], stages=("stage1", "stage2"))
    assert (two_stage_run / "stage2" / "stage2.pt").is_file()
    assert (two_stage_run / "cache").is_dir()
    # a still camera's ATE is the scale of the problem: the entry records it for comparison
    assert metrics["synthetic-009"]["still_camera_ate_m"] > 1.0


def test_the_baseline_recipe_writes_every_output(smoke_baseline):
    assert_run_folder(smoke_baseline.out, "baseline", ["synthetic-009"], stages=("stage1",))
    assert not (smoke_baseline.out / "stage2").exists()


# the same main as the baseline's with another preset variant (recipes/one_layer.py, two_layer.py)
@pytest.mark.slow
@pytest.mark.parametrize("recipe", ["one_layer", "two_layer"])
def test_stage1_recipes_write_every_output(recipe, tmp_path):
    ran(run_recipe(recipe, "--preset", "smoke", "--quiet", "--out", str(tmp_path)))
    assert_run_folder(tmp_path, recipe, ["synthetic-009"], stages=("stage1",))
    assert not (tmp_path / "stage2").exists()


def test_evaluate_reproduces_the_recipe_metrics(two_stage_run, tmp_path):
    proc = run_recipe(
        "evaluate",
        "--checkpoint",
        str(two_stage_run / "stage2" / "stage2.pt"),
        "--preset",
        "smoke",
        "--quiet",
        "--out",
        str(tmp_path),
        "--depth",
    )
    ran(proc)
    assert "| Method |" in proc.stdout
    ours = json.loads((tmp_path / "metrics.json").read_text())["synthetic-009"]
    recipe = json.loads((two_stage_run / "metrics.json").read_text())["synthetic-009"]
    assert ours["ate_m"] == pytest.approx(recipe["ate_m"], rel=1e-6)


def test_a_kitti_layout_folder_runs(shared_data, tmp_path):
    """The real KITTI clip (sequence 06, grey camera 0) through the two-stage recipe, test-time
    training from the weights of an earlier run (``--init``)."""
    config = experiment_preset("two_stage", "smoke")
    torch.manual_seed(1)
    earlier = VOModel.from_config(config.model)
    save_checkpoint(tmp_path / "earlier.pt", earlier, config, stage=2)
    out = tmp_path / "run"
    proc = run_recipe(
        "two_stage",
        "--data",
        "kitti_odometry",
        "--root",
        str(shared_data / "kitti_odometry"),
        "--train",
        "06",
        "--test",
        "06",
        "--camera",
        "0",
        "--preset",
        "smoke",
        "--quiet",
        "--out",
        str(out),
        "--init",
        str(tmp_path / "earlier.pt"),
    )
    ran(proc)
    stage1 = load_checkpoint(out / "stage1.pt")
    assert stage1.extra["initialised_from"] == str(tmp_path / "earlier.pt")
    # trained from the earlier weights: close to them, not to a fresh initialisation
    moved = max((stage1.state_dict[k] - v).abs().max().item() for k, v in earlier.named_parameters())
    assert 0 < moved < 0.1  # a few Adam steps of lr 1e-3 (a fresh initialisation differs by far more)
    tmp_path = out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    (name,) = metrics
    assert metrics[name]["path_length_m"] == pytest.approx(60, rel=0.2)
    assert math.isfinite(metrics[name]["ate_m"]) and math.isfinite(metrics[name]["geometric_baseline"]["ate_m"])
    assert len(read_trajectory(tmp_path / "trajectories" / f"{name}.txt", fmt="kitti")[0]) == 51


def test_a_wrong_root_is_a_clear_error(tmp_path):
    proc = run_recipe(
        "two_stage", "--data", "kitti_odometry", "--root", str(tmp_path / "nowhere"), "--out", str(tmp_path)
    )
    assert proc.returncode == 2
    assert "--root" in proc.stderr and "nowhere" in proc.stderr and "does not exist" in proc.stderr


def test_init_weights_of_other_networks_are_refused_naming_what_differs(tmp_path):
    config = experiment_preset("baseline", "smoke")
    save_checkpoint(tmp_path / "baseline.pt", VOModel.from_config(config.model), config, stage=1)
    with pytest.raises(CheckpointError, match=r"baseline\.pt: --init needs the same networks.*pose_net"):
        initial_model(tmp_path / "baseline.pt", experiment_preset("two_stage", "smoke"))
    model = initial_model(tmp_path / "baseline.pt", config)
    assert model.training and all(
        torch.equal(a, b)
        for a, b in zip(model.state_dict().values(), load_checkpoint(tmp_path / "baseline.pt").state_dict.values())
    )
    proc = run_recipe("baseline", "--preset", "smoke", "--init", str(tmp_path / "missing.pt"), "--out", str(tmp_path))
    assert proc.returncode == 2 and "--init" in proc.stderr and "missing.pt" in proc.stderr


def test_an_unknown_option_is_a_clear_error(tmp_path):
    proc = run_recipe("baseline", "--preset", "smoke", "--epochz", "3")
    assert proc.returncode == 2
    assert "unrecognized arguments: --epochz" in proc.stderr


def test_a_missing_sequence_names_its_folder(shared_data, tmp_path):
    proc = run_recipe(
        "baseline",
        "--data",
        "kitti_odometry",
        "--root",
        str(shared_data / "kitti_odometry"),
        "--train",
        "06",
        "--test",
        "07",
        "--camera",
        "0",
        "--preset",
        "smoke",
        "--quiet",
        "--out",
        str(tmp_path),
    )
    assert proc.returncode != 0
    assert "07" in proc.stderr and "sequence" in proc.stderr


def test_ablations_of_two_variants_share_stage_1_and_write_their_rows(tmp_path):
    proc = run_recipe(
        "ablations", "--preset", "smoke", "--quiet", "--out", str(tmp_path), "--variants", "two_layer", "two_stage",
        timeout=900,
    )  # fmt: skip
    ran(proc)
    table1 = (tmp_path / "table1.md").read_text()
    assert "| 2-layer ConvLSTM |" in table1 and "| 2-layer + two-stage |" in table1 and "| Baseline |" not in table1
    assert (tmp_path / "two_layer" / "stage1.pt").is_file() and not (tmp_path / "two_stage" / "stage1.pt").exists()
    assert "### 2-layer + two-stage\n\nSeeds: 0." in (tmp_path / "seeds.md").read_text()


@pytest.mark.slow  # test_ablations_of_two_variants_share_stage_1_and_write_their_rows covers it in the default run
def test_ablations_write_the_papers_tables(tmp_path):
    proc = run_recipe(
        "ablations", "--preset", "smoke", "--quiet", "--out", str(tmp_path), "--seed", "3", "--seeds", "3", timeout=900
    )
    ran(proc)
    tables = {
        "table1.md": ["Baseline", "1-layer ConvLSTM", "2-layer ConvLSTM", "2-layer + two-stage"],
        "table7.md": ["Full", "w/o cycle consistency", "w/o pose features", "w/o depth features", "w/o memory buffer"],
        "table8.md": ["49 frames", "73 frames", "97 frames"],
        "table_norm.md": ["rho with L1", "rho with L2 (paper)"],
    }
    for name, rows in tables.items():
        text = (tmp_path / name).read_text()
        assert "synthetic-009 RMSE (m)" in text and "Rel. trans. (%)" in text and "Rel. rot. (deg/m)" in text
        for row in [*rows, "Geometric (OpenCV E + RANSAC)"]:
            assert f"| {row} |" in text, (name, row)
    seeds = (tmp_path / "seeds.md").read_text()
    for row in tables["table1.md"]:
        assert f"### {row}\n\nSeeds: 3." in seeds
    assert "| synthetic-009 |" in seeds and "±" in seeds
    assert "seed: 3" in (tmp_path / "two_stage" / "config.yaml").read_text()
    # variants that share a stage trained it once: two_layer's stage 1 is two_stage's
    stage1, stage2 = tmp_path / "two_layer" / "stage1.pt", tmp_path / "two_stage" / "stage2" / "stage2.pt"
    assert stage1.is_file()
    assert not (tmp_path / "two_stage" / "stage1.pt").exists()

    # Some rows, resumed: finished stages are kept and scored again; a new seed trains its rows.
    trained = stage1.read_bytes(), stage2.read_bytes()
    proc = run_recipe(
        "ablations", "--preset", "smoke", "--quiet", "--out", str(tmp_path), "--seed", "3", "--seeds", "3", "4",
        "--variants", "baseline", "two_stage", "stage2_49", "--resume", timeout=900,
    )  # fmt: skip
    ran(proc)
    assert (stage1.read_bytes(), stage2.read_bytes()) == trained
    table8 = (tmp_path / "table8.md").read_text()
    assert "| 49 frames |" in table8 and "| 97 frames |" in table8 and "| 73 frames |" not in table8
    seeds = (tmp_path / "seeds.md").read_text()
    assert "### Baseline\n\nSeeds: 3, 4." in seeds and "### 2-layer + two-stage\n\nSeeds: 3, 4." in seeds
    assert "1-layer ConvLSTM" not in seeds
    assert (tmp_path / "baseline_seed4" / "stage1.pt").is_file()
    assert "synthetic-009" in json.loads((tmp_path / "baseline_seed4" / "metrics.json").read_text())
    assert (tmp_path / "two_stage_seed4" / "stage2" / "stage2.pt").is_file()


def test_a_split_with_missing_sequences_lists_them(shared_data, tmp_path):
    proc = run_recipe(
        "baseline",
        "--data",
        "kitti_odometry",
        "--root",
        str(shared_data / "kitti_odometry"),
        "--split",
        "kitti_odometry",
        "--camera",
        "0",
        "--preset",
        "smoke",
        "--quiet",
        "--out",
        str(tmp_path),
    )
    assert proc.returncode != 0
    # The shared folder holds clips of 00 and 06 only: every other sequence of the split is named.
    missing_line = next(line for line in proc.stderr.splitlines() if "missing" in line.lower())
    for missing in ("01", "02", "03", "04", "05", "07", "08", "09", "10"):
        assert missing in missing_line
    for present in ("00", "06"):
        assert f"'{present}'" not in missing_line and f" {present}," not in missing_line
