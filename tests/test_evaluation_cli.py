"""The command line and the results writer (Markdown and JSON with the paper's columns)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import pytest

from ltmvo.evaluation.__main__ import main
from ltmvo.evaluation.metrics import ate, kitti_relative_errors, tum_ate
from ltmvo.evaluation.results import (
    ResultRow,
    evaluate_trajectory,
    read_results_json,
    results_markdown,
    write_results_json,
    write_results_markdown,
)
from ltmvo.evaluation.trajectory import read_trajectory, write_trajectory

# ---------------------------------------------------------------------------------------------
# results writer


def rows() -> list[ResultRow]:
    return [
        ResultRow("Ours", "09", 11.3, 3.49, 0.0100, lengths=tuple(range(100, 900, 100)), num_segments=9),
        ResultRow("Ours", "10", 7.9, 5.81, 0.0176),
        ResultRow("ORB-SLAM2", "09", 8.3),  # no relative errors: "–"
    ]


def test_markdown_has_the_papers_columns_per_sequence():
    text = results_markdown(rows())
    lines = text.splitlines()
    assert lines[0] == (
        "| Method | 09 RMSE (m) | 09 Rel. trans. (%) | 09 Rel. rot. (deg/m) "
        "| 10 RMSE (m) | 10 Rel. trans. (%) | 10 Rel. rot. (deg/m) |"
    )
    assert lines[2] == "| Ours | 11.300 | 3.49 | 0.0100 | 7.900 | 5.81 | 0.0176 |"
    assert lines[3] == "| ORB-SLAM2 | 8.300 | – | – | – | – | – |"
    assert "not the KITTI" not in text
    short = results_markdown([ResultRow("Ours", "clip", 0.1, 1.0, 0.01, lengths=(10.0, 20.0))])
    assert "segments of 10, 20 m: not the KITTI benchmark's" in short
    with pytest.raises(ValueError, match="rows"):
        results_markdown([])


def test_json_round_trip_keeps_nan(tmp_path):
    path = write_results_json(tmp_path / "r.json", rows())
    payload = json.loads(path.read_text())
    assert payload["columns"]["Rel. trans. (%)"] == "rel_trans_percent"
    assert payload["rows"][2]["rel_trans_percent"] is None
    back = read_results_json(path)
    assert back[:2] == rows()[:2]
    assert back[2].method == "ORB-SLAM2" and math.isnan(back[2].rel_trans_percent)
    md = write_results_markdown(tmp_path / "r.md", rows())
    assert md.read_text() == results_markdown(rows())


def test_read_results_json_rejects_other_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"rows": [{"method": "x"}]}')
    with pytest.raises(ValueError, match="row 1"):
        read_results_json(bad)
    bad.write_text("not json")
    with pytest.raises(ValueError, match="not a results file"):
        read_results_json(bad)


# ---------------------------------------------------------------------------------------------
# command line


@pytest.fixture(scope="module")
def kitti_files(shared_data):
    folder = shared_data / "trajectories"
    return folder / "KITTI_00_gt.txt", folder / "KITTI_00_ORB.txt"


def test_cli_kitti_table_and_files(kitti_files, tmp_path, capsys):
    gt_path, est_path = kitti_files
    out = tmp_path / "out"
    rc = main(
        [
            str(gt_path),
            str(est_path),
            "--names",
            "ORB-SLAM2",
            "--sequence",
            "00",
            "--plot",
            str(out / "traj.png"),
            "--plot-errors",
            str(out / "err.png"),
            "--json",
            str(out / "r.json"),
            "--markdown",
            str(out / "r.md"),
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    gt, _ = read_trajectory(gt_path)
    est, _ = read_trajectory(est_path)
    rel = kitti_relative_errors(gt, est, align="sim3")
    row = read_results_json(out / "r.json")[0]
    assert row == evaluate_trajectory(gt, est, method="ORB-SLAM2", sequence="00")
    assert row.ate_rmse_m == pytest.approx(ate(gt, est))
    assert row.rel_trans_percent == pytest.approx(rel.translation_percent)
    assert f"| ORB-SLAM2 | {row.ate_rmse_m:.3f} | {row.rel_trans_percent:.2f} |" in printed
    assert (out / "r.md").read_text() == printed
    assert cv2.imread(str(out / "traj.png")).shape == (800, 800, 3)
    assert cv2.imread(str(out / "err.png")).shape == (420, 1000, 3)


def test_cli_tum(shared_data, capsys):
    folder = shared_data / "trajectories"
    gt_path, est_path = folder / "fr2_desk_groundtruth.txt", folder / "fr2_desk_ORB_kf_mono.txt"
    assert main([str(gt_path), str(est_path), "--format", "tum", "--names", "ORB"]) == 0
    printed = capsys.readouterr().out
    gt, gt_stamps = read_trajectory(gt_path, "tum")
    est, est_stamps = read_trajectory(est_path, "tum")
    assert f"| ORB | {tum_ate(gt_stamps, gt, est_stamps, est):.3f} | – | – |" in printed


def test_cli_short_lengths_and_alignment(shared_data, tmp_path, capsys):
    gt, _ = read_trajectory(shared_data / "kitti_odometry" / "poses" / "06.txt")
    gt = gt[:51]
    est = gt.copy()
    est[:, :3, 3] *= 0.5
    gt_path = write_trajectory(tmp_path / "gt.txt", gt)
    est_path = write_trajectory(tmp_path / "est.txt", est)
    assert main([str(gt_path), str(est_path), "--lengths", "10", "20", "--json", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    assert "not the KITTI benchmark's" in printed
    row = read_results_json(tmp_path / "r.json")[0]
    assert row.ate_rmse_m == pytest.approx(0.0, abs=1e-9) and row.rel_trans_percent == pytest.approx(0.0, abs=1e-9)
    assert main([str(gt_path), str(est_path), "--align", "se3", "--json", str(tmp_path / "r.json")]) == 0
    row = read_results_json(tmp_path / "r.json")[0]
    assert row.ate_rmse_m > 1.0 and math.isnan(row.rel_trans_percent)  # half scale; a 60 m clip has no 100 m segment


def test_cli_errors_name_the_file(kitti_files, tmp_path, capsys):
    gt_path, _ = kitti_files
    short = tmp_path / "short.txt"
    short.write_text("\n".join(gt_path.read_text().splitlines()[:100]) + "\n")
    assert main([str(gt_path), str(short)]) == 2
    assert f"{short}: 100 poses" in capsys.readouterr().err
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0\n")
    assert main([str(gt_path), str(bad)]) == 2
    assert f"{bad}:2:" in capsys.readouterr().err
    assert main([str(gt_path), str(gt_path), "--format", "tum", "--plot-errors", str(tmp_path / "e.png")]) == 2
    assert "--plot-errors" in capsys.readouterr().err


def test_module_entry_point(kitti_files):
    gt_path, est_path = kitti_files
    result = subprocess.run(
        [sys.executable, "-m", "ltmvo.evaluation", str(gt_path), str(est_path), "--names", "ORB"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[2].startswith("| ORB | 0.938 |")
