"""The command line and the results writer (Markdown and JSON with the paper's columns)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.tools import file_interface
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.evaluation.__main__ import main, stride_of
from ltmvo.evaluation.metrics import ate, kitti_relative_errors, tum_ate
from ltmvo.evaluation.results import (
    ResultRow,
    evaluate_trajectory,
    read_results_json,
    results_markdown,
    write_results_json,
    write_results_markdown,
)
from ltmvo.evaluation.scoring import score_trajectory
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
    gt = np.tile(np.eye(4), (30, 1, 1))
    gt[:, 2, 3] = np.arange(30.0)
    gt[:, 0, 3] = 0.01 * np.arange(30.0) ** 2
    est = gt.copy()
    est[:, :3, 3] *= 2.0
    ours, still = score_trajectory(gt, est), score_trajectory(gt, np.tile(np.eye(4), (30, 1, 1)))
    path = write_results_json(tmp_path / "r.json", {"clip": {"Ours": ours, "Still": still}})
    payload = json.loads(path.read_text())
    assert payload["clip"]["Ours"]["t_rel_percent"] == pytest.approx(0.0, abs=1e-9)
    assert payload["clip"]["Still"]["ate_m"] is None and payload["clip"]["Still"]["lengths_m"] == ours["lengths_m"]
    back = read_results_json(path)
    assert back[0] == ResultRow.from_scores("Ours", "clip", ours)
    assert back[1].method == "Still" and math.isnan(back[1].ate_m) and math.isnan(back[1].t_rel_percent)
    md = write_results_markdown(tmp_path / "r.md", rows())
    assert md.read_text() == results_markdown(rows())


def test_results_files_of_the_earlier_layout_still_read(tmp_path):
    old = tmp_path / "old.json"
    old.write_text(
        json.dumps(
            {
                "columns": {"RMSE (m)": "ate_rmse_m"},
                "rows": [
                    {
                        "method": "Ours",
                        "sequence": "09",
                        "ate_rmse_m": 11.3,
                        "rel_trans_percent": 3.49,
                        "rel_rot_deg_per_m": 0.01,
                        "align": "sim3",
                        "num_poses": 1591,
                        "lengths": [100, 200],
                        "num_segments": 9,
                    },
                    {"method": "ORB", "sequence": "09", "ate_rmse_m": 8.3, "rel_trans_percent": None},
                ],
            }
        )
    )
    back = read_results_json(old)
    assert back[0] == ResultRow("Ours", "09", 11.3, 3.49, 0.01, num_poses=1591, lengths=(100.0, 200.0), num_segments=9)
    assert back[1].ate_m == 8.3 and math.isnan(back[1].t_rel_percent)


def test_read_results_json_rejects_other_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"rows": [{"method": "x"}]}')
    with pytest.raises(ValueError, match="row 1"):
        read_results_json(bad)
    bad.write_text('{"09": {"Ours": {"rmse": 1.0}}}')
    with pytest.raises(ValueError, match="no scores"):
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
            "--delta",
            "10",  # evo's RPE between every pose and the next takes ~10 s on KITTI 00
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    gt, _ = read_trajectory(gt_path)
    est, _ = read_trajectory(est_path)
    rel = kitti_relative_errors(gt, est, align="sim3")
    row = read_results_json(out / "r.json")[0]
    assert row == evaluate_trajectory(gt, est, method="ORB-SLAM2", sequence="00")
    assert row.ate_m == pytest.approx(ate(gt, est))
    assert row.t_rel_percent == pytest.approx(rel.translation_percent)
    assert f"| ORB-SLAM2 | {row.ate_m:.3f} | {row.t_rel_percent:.2f} |" in printed
    assert printed.startswith((out / "r.md").read_text())  # the table, then evo's statistics
    assert cv2.imread(str(out / "traj.png")).shape == (800, 800, 3)
    assert cv2.imread(str(out / "err.png")).shape == (420, 1000, 3)


def test_cli_tum(shared_data, capsys):
    folder = shared_data / "trajectories"
    gt_path, est_path = folder / "fr2_desk_groundtruth.txt", folder / "fr2_desk_ORB_kf_mono.txt"
    assert main([str(gt_path), str(est_path), "--format", "tum", "--names", "ORB"]) == 0
    printed = capsys.readouterr().out
    with pytest.warns(UserWarning, match="repeats"):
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
    assert row.ate_m == pytest.approx(0.0, abs=1e-9) and row.t_rel_percent == pytest.approx(0.0, abs=1e-9)
    assert row.lengths == (10.0, 20.0)
    args = [str(gt_path), str(est_path), "--align", "se3", "--lengths", "100", "--json", str(tmp_path / "r.json")]
    assert main(args) == 0
    row = read_results_json(tmp_path / "r.json")[0]
    assert row.ate_m > 1.0 and math.isnan(row.t_rel_percent)  # half scale; a 60 m clip has no 100 m segment
    assert main([str(gt_path), str(est_path), "--json", str(tmp_path / "r.json")]) == 0
    row = read_results_json(tmp_path / "r.json")[0]  # default: 10..80 % of the 60 m path, said so
    assert len(row.lengths) == 8 and row.lengths[0] < 10 and row.num_segments > 0
    assert "not the KITTI benchmark's" in capsys.readouterr().out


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


def test_a_strided_estimate_is_named_and_scored_with_stride(shared_data, tmp_path, capsys):
    gt, _ = read_trajectory(shared_data / "kitti_odometry" / "poses" / "06.txt")
    gt_path = write_trajectory(tmp_path / "gt.txt", gt[:51])
    est_path = write_trajectory(tmp_path / "est.txt", gt[:51:3])  # 17 poses: frames 0, 3, ..., 48
    assert main([str(gt_path), str(est_path)]) == 2
    err = capsys.readouterr().err
    assert f"{est_path}: 17 poses, but {gt_path} has 51" in err
    assert "seems to take every third frame: pass --stride 3" in err
    assert len(err.strip().splitlines()) == 1
    assert main([str(gt_path), str(est_path), "--stride", "3", "--json", str(tmp_path / "r.json")]) == 0
    row = read_results_json(tmp_path / "r.json")[0]
    assert row.ate_m == pytest.approx(0.0, abs=1e-9)
    assert main([str(gt_path), str(est_path), "--stride", "2"]) == 2
    assert "(26 at --stride 2)" in capsys.readouterr().err
    assert main([str(gt_path), str(est_path), "--format", "tum", "--stride", "3"]) == 2
    assert "--stride: TUM files" in capsys.readouterr().err


@given(st.integers(0, 2000), st.integers(2, 9))
def test_stride_of_finds_a_stride_that_gives_the_count(extra, stride):
    n_gt = stride + 1 + extra  # two poses at least in the estimate
    n_est = len(range(0, n_gt, stride))
    found = stride_of(n_est, n_gt)
    assert found is not None and len(range(0, n_gt, found)) == n_est and found <= stride
    assert stride_of(n_gt, n_gt) is None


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


# ---------------------------------------------------------------------------------------------
# evo's statistics, evo's result files


def _evo_kitti(folder):
    ref = file_interface.read_kitti_poses_file(str(folder / "KITTI_00_gt.txt"))
    est = file_interface.read_kitti_poses_file(str(folder / "KITTI_00_ORB.txt"))
    est.align(ref, correct_scale=True)  # evo_ape -as
    return ref, est


def _evo_stats(metric, ref, est) -> dict[str, float]:
    metric.process_data((ref, est))
    return metric.get_all_statistics()


def _cli_entry(tmp_path, args) -> dict:
    assert main([*args, "--names", "est", "--sequence", "seq", "--json", str(tmp_path / "r.json")]) == 0
    return json.loads((tmp_path / "r.json").read_text())["seq"]["est"]


def test_ape_and_rpe_statistics_are_evos(kitti_files, tmp_path, capsys):
    gt_path, est_path = kitti_files
    ref, est = _evo_kitti(gt_path.parent)
    entry = _cli_entry(tmp_path, [str(gt_path), str(est_path), "--delta", "10"])
    ape = _evo_stats(evo_metrics.APE(evo_metrics.PoseRelation.translation_part), ref, est)
    assert set(ape) == {"rmse", "mean", "median", "std", "min", "max", "sse"}
    assert entry["ape"] == pytest.approx(ape, rel=1e-9)
    assert entry["ape"]["rmse"] == pytest.approx(entry["ate_m"], rel=1e-12)
    rpe_t = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, 10, evo_metrics.Unit.frames, all_pairs=False)
    rpe_r = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, 10, evo_metrics.Unit.frames, all_pairs=False)
    assert entry["rpe"]["delta"] == 10 and entry["rpe"]["delta_unit"] == "f"
    assert entry["rpe"]["translation_m"] == pytest.approx(_evo_stats(rpe_t, ref, est), rel=1e-9)
    assert entry["rpe"]["rotation_deg"] == pytest.approx(_evo_stats(rpe_r, ref, est), rel=1e-9)
    printed = capsys.readouterr().out
    assert f"rmse {ape['rmse']:.6g}  mean {ape['mean']:.6g}  median {ape['median']:.6g}" in printed
    assert f"= {100 * entry['r_rel_deg_per_m']:.4g} deg/100 m" in printed  # the devkit's rotation error
    metres = _cli_entry(tmp_path, [str(gt_path), str(est_path), "--delta", "100", "--delta-unit", "m"])
    rpe_m = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, 100, evo_metrics.Unit.meters, all_pairs=False)
    assert metres["rpe"]["translation_m"] == pytest.approx(_evo_stats(rpe_m, ref, est), rel=1e-9)
    assert main([str(gt_path), str(est_path), "--delta", "1.5"]) == 2
    assert "--delta: a whole number of frames" in capsys.readouterr().err


def test_tum_ape_with_evo_sync_is_evo_ape(shared_data, tmp_path, capsys):
    folder = shared_data / "trajectories"
    gt_path, est_path = folder / "fr2_desk_groundtruth.txt", folder / "fr2_desk_ORB_kf_mono.txt"
    ref = file_interface.read_tum_trajectory_file(str(gt_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est)  # evo_ape's default --t_max_diff 0.01
    est.align(ref, correct_scale=True)
    expected = _evo_stats(evo_metrics.APE(evo_metrics.PoseRelation.translation_part), ref, est)
    entry = _cli_entry(tmp_path, [str(gt_path), str(est_path), "--sync", "evo"])
    assert entry["sync"] == {"method": "evo", "max_diff_s": 0.01, "offset_s": 0.0, "pairs": 118}
    assert entry["num_poses"] == 118 and entry["ape"] == pytest.approx(expected, rel=1e-9)
    captured = capsys.readouterr()
    assert "est: 118 pairs of 157 poses, --sync evo" in captured.out
    assert "line 10863 repeats line 10862" in captured.err  # the file's one repeated stamp, named once
    tum = _cli_entry(tmp_path, [str(gt_path), str(est_path)])
    assert tum["sync"]["method"] == "tum" and tum["sync"]["pairs"] == 122 and tum["sync"]["max_diff_s"] == 0.02
    assert "est: 122 pairs of 157 poses, --sync tum (TUM associate.py" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:  # argparse's usage error
        main([str(gt_path), str(est_path), "--sync", "evo", "--max-diff", "inf"])
    assert exit_info.value.code == 2 and "--max-diff: expected a positive finite number" in capsys.readouterr().err


def test_results_files_are_read_by_evo(kitti_files, shared_data, tmp_path):
    gt_path, est_path = kitti_files
    out = tmp_path / "res"
    entry = _cli_entry(tmp_path, [str(gt_path), str(est_path), "--save-results", str(out), "--delta", "10"])
    ape = file_interface.load_res_file(str(out / "est_ape.zip"), load_trajectories=True)
    assert ape.stats == pytest.approx(entry["ape"], rel=1e-12)
    assert ape.np_arrays["error_array"].shape == (4541,) and set(ape.trajectories) == {"reference", "estimate"}
    rpe = file_interface.load_res_file(str(out / "est_rpe.zip"))
    assert rpe.stats == pytest.approx(entry["rpe"]["translation_m"], rel=1e-12)
    folder = shared_data / "trajectories"
    tum_args = [str(folder / "fr2_desk_groundtruth.txt"), str(folder / "fr2_desk_ORB_kf_mono.txt")]
    assert main([*tum_args, "--names", "orb", "--save-results", str(out)]) == 0
    tum = file_interface.load_res_file(str(out / "orb_ape.zip"))
    assert tum.np_arrays["timestamps"].shape == (122,) and tum.np_arrays["seconds_from_start"][0] == 0.0
    result = subprocess.run(
        ["evo_res", str(out / "est_ape.zip"), str(out / "orb_ape.zip"), "--use_filenames", "--no_warnings"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "est_ape.zip" in result.stdout and f"{entry['ape']['rmse']:.6f}"[:6] in result.stdout


# ---------------------------------------------------------------------------------------------
# formats and bad files


def test_format_is_detected_and_a_wrong_format_gets_a_hint(shared_data, capsys):
    folder = shared_data / "trajectories"
    tum = [str(folder / "freiburg1_xyz-groundtruth.txt"), str(folder / "freiburg1_xyz-ORB_kf_mono.txt")]
    assert main([*tum, "--names", "orb"]) == 0
    assert "orb: " in capsys.readouterr().out
    assert main([*tum, "--format", "kitti"]) == 2
    err = capsys.readouterr().err
    assert "looks like a TUM file" in err and "--format tum" in err and err.count("\n") == 1
    kitti = str(folder / "KITTI_00_gt.txt")
    assert main([kitti, tum[1]]) == 2
    assert "a TUM file, but" in capsys.readouterr().err
    assert main([kitti, kitti, "--sync", "evo"]) == 2
    assert "KITTI files have no timestamps" in capsys.readouterr().err


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ltmvo.evaluation", *args], capture_output=True, text=True, timeout=60)


def test_bad_files_end_in_one_line_and_exit_2(kitti_files, tmp_path):
    gt_path, _ = kitti_files
    binary = tmp_path / "image.txt"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00")
    latin = tmp_path / "latin.txt"
    latin.write_bytes("1.0 0 0 0 0 0 0 1 # \u00e9t\u00e9\n".encode("latin-1"))
    dup = tmp_path / "dup.txt"
    dup.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n2.0 3 0 0 0 0 0 1\n")
    cases = [
        ((str(gt_path), str(binary)), f"{binary}:1: not UTF-8 text"),
        ((str(latin), str(latin)), f"{latin}:1: not UTF-8"),
        (("/dev/zero", str(gt_path)), "/dev/zero:1: a line longer than"),
        ((str(gt_path), "/dev/zero"), "/dev/zero:1: a line longer than"),
        ((str(dup), str(dup)), f"{dup}: lines 2 and 3 have the same timestamp 2.0 but different poses"),
    ]
    for args, message in cases:
        start = time.perf_counter()
        result = _cli(*args)
        assert result.returncode == 2, (args, result.stderr)
        assert result.stderr.startswith("error: ") and message in result.stderr, result.stderr
        assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
        assert time.perf_counter() - start < 30


def test_help_is_quick_and_imports_no_torch():
    result = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "ltmvo.evaluation", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0 and "--sync" in result.stdout and "--delta-unit" in result.stdout
    imported = [line.split("|")[-1].strip() for line in result.stderr.splitlines() if line.startswith("import time")]
    assert imported and not [name for name in imported if name.split(".")[0] in ("torch", "numpy", "evo")]
    best = math.inf
    for _ in range(3):  # best of three: the machine may be busy
        start = time.perf_counter()
        assert _cli("--help").returncode == 0
        best = min(best, time.perf_counter() - start)
    assert best < 1.0


def test_the_parser_choices_are_the_librarys():
    from ltmvo.evaluation.__main__ import ALIGN_CHOICES, SYNC_CHOICES
    from ltmvo.evaluation.metrics import ALIGN_MODES
    from ltmvo.evaluation.trajectory import SYNC_MAX_DIFF

    assert ALIGN_CHOICES == ALIGN_MODES and set(SYNC_CHOICES) == set(SYNC_MAX_DIFF)


def test_an_unsorted_tum_estimate_is_sorted_by_timestamp_with_a_warning(shared_data, tmp_path, capsys):
    folder = shared_data / "trajectories"
    gt_path, est_path = folder / "fr2_desk_groundtruth.txt", folder / "fr2_desk_ORB_kf_mono.txt"
    lines = [line for line in est_path.read_text().splitlines() if line.strip() and not line.startswith("#")]
    shuffled = tmp_path / "shuffled.txt"
    shuffled.write_text("\n".join(np.random.default_rng(0).permutation(lines)) + "\n")
    expected = _cli_entry(tmp_path, [str(gt_path), str(est_path), "--sync", "evo"])
    capsys.readouterr()
    entry = _cli_entry(tmp_path, [str(gt_path), str(shuffled), "--sync", "evo"])
    for part in ("translation_m", "rotation_deg"):
        assert entry["rpe"][part] == pytest.approx(expected["rpe"][part], rel=1e-9)
    assert f"{shuffled}: the timestamps are not in increasing order" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flag, target",
    [
        ("--json", "file/scores.json"),
        ("--save-results", "file"),
        ("--plot", "/proc/ltmvo_plot.png"),
        ("--json", "n" * 300 + ".json"),
        ("--markdown", "/proc/ltmvo.md"),
    ],
)
def test_an_output_that_cannot_be_written_is_refused_before_the_work_naming_the_flag(
    kitti_files, tmp_path, capsys, monkeypatch, flag, target
):
    import ltmvo.evaluation.scoring as scoring

    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")

    def no_work(*args, **kwargs):
        raise AssertionError("the scores were computed before the output was checked")

    monkeypatch.setattr(scoring, "score_trajectory", no_work)
    gt_path, est_path = kitti_files
    assert main([str(gt_path), str(est_path), flag, target]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {flag}: cannot write ") and err.count("\n") == 1, err


def test_json_into_a_missing_folder_creates_the_folder(kitti_files, tmp_path):
    gt_path, est_path = kitti_files
    target = tmp_path / "missing" / "deeper" / "scores.json"
    assert main([str(gt_path), str(est_path), "--json", str(target)]) == 0
    assert "ate_m" in json.dumps(json.loads(target.read_text()))
