"""tools/: the experiment scripts behind RESULTS.md run on tiny inputs and print what their docstrings say."""

from __future__ import annotations

import json
import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ltmvo.nn.flownet_decoder import FlowNetS
from ltmvo.pretraining import save_pretrained
from ltmvo.shipped import shipped_checkpoint

TOOLS = Path(__file__).parents[1] / "tools"


@pytest.fixture
def run_tool(monkeypatch, capsys):
    """Run ``tools/NAME.py ARGS...`` in this process and return its stdout; torch's thread count is restored."""
    threads = torch.get_num_threads()

    def run(name: str, *args: str) -> str:
        monkeypatch.setattr(sys, "argv", [str(TOOLS / name), *args])
        try:
            runpy.run_path(str(TOOLS / name), run_name="__main__")
        finally:
            torch.set_num_threads(threads)
        return capsys.readouterr().out

    return run


def test_every_tool_is_smoke_tested_here():
    tested = {
        "rotation_bias.py",
        "depth_saturation.py",
        "depth_with_true_poses.py",
        "flow_on_synthetic_streets.py",
        "step_scale.py",
        "road_steps.py",
    }
    assert {path.name for path in TOOLS.glob("*.py")} == tested


def _kitti_rows(rotvecs: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """Camera-to-world poses as KITTI rows from per-frame motions: P_t = P_{t-1} T, T rotating by
    ``rotvecs[t-1]`` and moving by ``translations[t-1]`` in camera t-1."""
    pose, rows = np.eye(4), [np.eye(4)[:3].ravel()]
    for rotvec, translation in zip(rotvecs, translations, strict=True):
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), translation
        pose = pose @ step
        rows.append(pose[:3].ravel())
    return np.array(rows)


def _fit(out: str, kind: str, axis: str) -> tuple[float, float | None]:
    match = re.search(rf"{kind} {axis}: corr (-?[0-9.]+)(?: gain (-?[0-9.]+))?", out)
    assert match, out
    return float(match.group(1)), match.group(2) and float(match.group(2))


def test_rotation_bias_finds_an_estimate_that_turns_at_half_the_true_rate(run_tool, tmp_path):
    t = np.arange(40)[:, None]
    rotvecs = np.hstack([0.003 * np.cos(t / 2.0), 0.02 * np.sin(t / 3.0), 0.002 * np.sin(t / 4.0)])
    translations = np.hstack([0.05 * np.sin(t / 6.0), 0.01 * np.cos(t / 7.0), 1.0 + 0.2 * np.cos(t / 5.0)])
    np.savetxt(tmp_path / "gt.txt", _kitti_rows(rotvecs, translations))
    np.savetxt(tmp_path / "est.txt", _kitti_rows(rotvecs * [1.0, 0.5, 1.0], translations))
    out = run_tool("rotation_bias.py", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt"))
    corr, gain = _fit(out, "rot", "y")
    assert corr > 0.999 and gain == pytest.approx(0.5, abs=0.01)
    corr, gain = _fit(out, "rot", "x")
    assert corr > 0.99 and gain == pytest.approx(1.0, abs=0.05)
    assert _fit(out, "trans", "z")[0] > 0.999


def test_rotation_bias_streams_a_checkpoint(run_tool):
    out = run_tool("rotation_bias.py", "--checkpoint", str(shipped_checkpoint()), "--frames", "10")
    assert "motion_correlation" in out and re.search(r"rot y: corr -?[0-9.]+ gain", out), out


def test_depth_saturation_reports_the_quantiles_of_a_checkpoint(run_tool):
    out = run_tool("depth_saturation.py", str(shipped_checkpoint()))
    match = re.search(r"saturated \(sigmoid > 0\.999\) ([0-9.]+)", out)
    assert match and 0.0 <= float(match.group(1)) <= 1.0, out
    assert "sigmoid p1/p50/p99" in out and "depth p1/p50/p99" in out


def test_depth_with_true_poses_trains_a_step_and_scores_both_test_sequences(run_tool):
    out = run_tool("depth_with_true_poses.py", "--steps", "1", "--eval-every", "1", "--threads", "1", "--learn-scale")
    (line,) = out.splitlines()
    report = json.loads(line)
    assert report["step"] == 1 and np.isfinite(report["loss"])
    scores = [value for key, value in report.items() if key.startswith("synthetic")]
    assert len(scores) == 2 and all(0 < s["abs_rel"] and 0 <= s["a1"] <= 1 for s in scores)


def test_flow_on_synthetic_streets_scores_a_pretraining_checkpoint(run_tool, tmp_path):
    torch.manual_seed(0)
    checkpoint = save_pretrained(
        tmp_path / "flow.pt", FlowNetS.of_width(0.125), {"width": 0.125, "image_size": [64, 128]}
    )
    out = run_tool("flow_on_synthetic_streets.py", "--checkpoint", str(checkpoint), "--pairs", "2", "--gap", "1")
    result = json.loads(out)
    assert result["pairs"] == 2 and result["size"] == [64, 128] and 0 < result["valid_fraction"] <= 1
    assert all(np.isfinite(result[name]) for name in ("pretrained", "untrained", "zero flow"))


def test_step_scale_scores_each_correction_of_both_poses_on_a_real_clip(run_tool, shared_data):
    root = str(shared_data / "kitti_odometry")
    out = run_tool("step_scale.py", "--root", root, "--sequence", "06", "--frames", "8", "--threads", "1")
    rows = [line.split("|")[1:-1] for line in out.splitlines() if line.startswith(("| learned", "| refined"))]
    assert len(rows) == 14, out
    table = {(pose.strip(), name.strip()): [cell.strip() for cell in cells] for pose, name, *cells in rows}
    for pose in ("learned", "refined"):
        assert float(table[pose, "true step lengths (reads the truth)"][-1]) == 0.0
        assert float(table[pose, "as estimated"][-1]) > 0.0
        assert all(np.isfinite(float(cells[0])) for (p, _), cells in table.items() if p == pose)


def test_road_steps_scores_the_level_road_with_the_true_motion_on_a_real_clip(run_tool, shared_data):
    root = str(shared_data / "kitti_odometry")
    out = run_tool("road_steps.py", "--root", root, "--sequence", "06", "--frames", "6", "--threads", "1")
    assert "road frames 185x613" in out, out
    median = float(re.search(r"median ([0-9.]+)", out).group(1))
    assert 0.8 < median < 1.3, out  # a found step near the true one (the truth's motion, 1.65 m)
    assert "no step found: 0 of 5 frame pairs" in out
