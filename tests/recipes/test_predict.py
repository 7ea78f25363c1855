"""recipes/predict.py: a smoke checkpoint on a tiny video, an image folder and the synthetic source."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from envs.sources import ImageFolder, Resized, SyntheticSource, VideoFile
from ltmvo.checkpoints import load_model, save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.evaluation import score_trajectory
from ltmvo.evaluation.blind import STRAIGHT_LINE, straight_line
from ltmvo.evaluation.trajectory import read_trajectory, relative_poses, write_trajectory
from ltmvo.nn.depth_net import disp_to_depth
from ltmvo.nn.vo_model import VOModel
from recipes.experiment.cli import run_main
from recipes.experiment.intrinsics import resolve_intrinsics
from recipes.experiment.predict import open_frames, predict_sources
from recipes.predict import main

N, H, W = 30, 64, 128
K_TEXT = "100,90,63.5,31.5"


def frames() -> list[np.ndarray]:
    source = SyntheticSource(9, N, H, W)
    return [source.image(i) for i in range(N)]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("inputs")
    torch.manual_seed(0)
    config = experiment_preset("two_stage", "smoke")
    checkpoint = save_checkpoint(folder / "smoke.pt", VOModel.from_config(config.model), config, stage=2)
    video = folder / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (W, H))
    assert writer.isOpened()
    images = folder / "images"
    images.mkdir()
    for i, image in enumerate(frames()):
        writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(images / f"{i:04d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    writer.release()
    calib = folder / "calib.txt"
    calib.write_text("P0: 50 0 60 0 0 50 30 0 0 0 1 0\nP2: 110 0 64 1 0 105 32 0 0 0 1 0\n")
    return {"checkpoint": checkpoint, "video": video, "images": images, "calib": calib}


def predict(*argv: str) -> None:
    """predict.py quietly, with the learned pose unless ``argv`` names one: the refined pose, the
    default on real frames, costs a few optimiser steps a frame, and its own tests run it."""
    argv = [*map(str, argv)]
    predict_at_defaults(*argv, *([] if "--pose" in argv else ["--pose", "learned"]))


def predict_at_defaults(*argv: str) -> None:
    run_main(lambda: main(["--quiet", *map(str, argv)]))


@pytest.fixture(scope="module")
def video_run(inputs, tmp_path_factory):
    """One prediction on the video with every output; its stdout."""
    out = tmp_path_factory.mktemp("video_run") / "pred"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        predict_at_defaults(
            "--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"],
            "--K", K_TEXT, "--out", out, "--save-depth", "--video",
        )  # fmt: skip
    return out, stdout.getvalue()


def png_is_a_picture(path: Path) -> None:
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] >= 50 and image.shape[1] >= 50, path
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 10, f"{path} is blank"


def test_one_pose_per_frame_and_both_plots(video_run):
    out, _ = video_run
    poses, _ = read_trajectory(out / "trajectories" / "video-clip.txt", fmt="kitti")
    assert poses.shape == (N, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)  # P_0 = I
    assert not (out / "trajectories" / "video-clip_gt.txt").exists() and not (out / "metrics.json").exists()
    for name in ("video-clip_topdown.png", "video-clip_3d.png"):
        png_is_a_picture(out / "plots" / name)


def test_on_real_frames_the_default_pose_is_refined_through_K(video_run, inputs, tmp_path):
    """The refinement warps through K: another principal point gives another trajectory, which the
    learned pose alone (reading only images) would not."""
    out, stdout = video_run
    assert "video-clip: --pose refined: the alignment error per frame pair" in stdout
    assert f"refined (medians of {N - 1})" in stdout
    refined, _ = read_trajectory(out / "trajectories" / "video-clip.txt", fmt="kitti")
    other_K = "100,90,40,31.5"
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"]]
    predict_at_defaults(*argv, "--K", other_K, "--out", tmp_path / "other", "--stride", 3)
    predict_at_defaults(*argv, "--K", K_TEXT, "--out", tmp_path / "same", "--stride", 3)
    same, _ = read_trajectory(tmp_path / "same" / "trajectories" / "video-clip-every3.txt", fmt="kitti")
    other, _ = read_trajectory(tmp_path / "other" / "trajectories" / "video-clip-every3.txt", fmt="kitti")
    assert np.abs(same - other).max() > 1e-3
    for K in (K_TEXT, other_K):
        predict(*argv, "--K", K, "--out", tmp_path / f"learned{K}", "--stride", 3, "--pose", "learned")
    learned = [
        read_trajectory(tmp_path / f"learned{K}" / "trajectories" / "video-clip-every3.txt", fmt="kitti")[0]
        for K in (K_TEXT, other_K)
    ]
    np.testing.assert_array_equal(learned[0], learned[1])
    assert not np.allclose(learned[0], same, atol=1e-4) and refined.shape == (N, 4, 4)


def test_save_depth_writes_the_models_disparity_per_frame(video_run, inputs):
    out, _ = video_run
    folder = out / "depth" / "video-clip"
    assert sorted(p.name for p in folder.glob("*.npy")) == [f"{i:06d}_disp.npy" for i in range(N)]
    pngs = sorted(f"{i:06d}_{kind}.png" for i in range(N) for kind in ("depth", "disp"))
    assert sorted(p.name for p in folder.glob("*.png")) == pngs
    model, config = load_model(inputs["checkpoint"])
    source = open_frames(inputs["video"], resolve_intrinsics("video", K=K_TEXT, calib=None, fov_deg=None))
    source = Resized(source, config.data.height, config.data.width)
    for i in (0, N // 2, N - 1):
        image = torch.from_numpy(source.image(i)).permute(2, 0, 1).float()[None, None] / 255.0
        with torch.inference_mode():
            working = model.depth(image)[0][0][0, 0:1]
        # saved at the input's size, from the working size by bilinear resizing
        expected = torch.nn.functional.interpolate(working, size=(H, W), mode="bilinear", align_corners=False)
        expected = expected[0, 0].numpy()
        saved = np.load(folder / f"{i:06d}_disp.npy")
        assert saved.dtype == np.float32 and saved.shape == (H, W) != (config.data.height, config.data.width)
        np.testing.assert_allclose(saved, expected, rtol=1e-5, atol=1e-6)
        colour = cv2.imread(str(folder / f"{i:06d}_disp.png"))
        assert colour.shape == (*saved.shape, 3)
        # the colour map follows the disparity: its brightest pixels sit where the disparity is high
        brightness = colour.astype(float).sum(axis=2)
        assert np.corrcoef(brightness.ravel(), np.minimum(saved, np.percentile(saved, 95)).ravel())[0, 1] > 0.9


def test_video_is_a_readable_mp4_with_one_frame_per_frame(video_run):
    out, _ = video_run
    capture = cv2.VideoCapture(str(out / "videos" / "video-clip.mp4"))
    assert capture.isOpened()
    count, first = 0, None
    while True:
        ok, image = capture.read()
        if not ok:
            break
        first = image if first is None else first
        count += 1
    capture.release()
    assert count == N
    assert first.shape[1] > first.shape[0]  # the frame beside the top-down panel
    assert not list((out / "videos").glob(".*"))  # no partial file left behind


def test_the_summary_lists_exactly_the_files_written(video_run):
    out, stdout = video_run
    listed = [line.strip() for line in stdout.split(f"Written in {out}/:")[1].strip().splitlines()]
    files = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != ".run.lock"}
    depth = {f for f in files if f.startswith("depth/")}
    assert f"depth/video-clip/ ({N} .npy, {2 * N} .png)" in listed
    assert {entry for entry in listed if not entry.startswith("depth/")} == files - depth
    assert "(no ground truth: no metrics)" in stdout


def test_each_intrinsics_flag_gives_the_K_the_source_uses(inputs):
    fov = 0.5 * W / math.tan(math.radians(35.0))
    expected = {
        ("--K", K_TEXT): np.array([[100.0, 0, 63.5], [0, 90.0, 31.5], [0, 0, 1]]),
        ("--calib", str(inputs["calib"])): np.array([[110.0, 0, 64], [0, 105.0, 32], [0, 0, 1]]),
        ("--fov-deg", 70.0): np.array([[fov, 0, (W - 1) / 2], [0, fov, (H - 1) / 2], [0, 0, 1]]),
    }
    for (flag, value), K in expected.items():
        given = {"K": None, "calib": None, "fov_deg": None} | {flag.lstrip("-").replace("-", "_"): value}
        intrinsics = resolve_intrinsics("video", **given)
        for root, kind in ((inputs["video"], VideoFile), (inputs["images"], ImageFolder)):
            source = open_frames(root, intrinsics)
            assert isinstance(source, kind) and len(source) == N
            np.testing.assert_allclose(source.K, K, rtol=1e-12)


def test_the_working_size_scales_K(inputs):
    from recipes.experiment.cli import parse_recipe_args, recipe_parser
    from recipes.experiment.predict import working_data

    args, _ = parse_recipe_args(
        recipe_parser("", config=False), "predict", ["--data", "video", "--root", str(inputs["video"])]
    )
    _, config = load_model(inputs["checkpoint"])
    intrinsics = resolve_intrinsics("video", K=K_TEXT, calib=None, fov_deg=None)
    (source,) = predict_sources(args, working_data(args, config.data), intrinsics)
    assert source.image_size == (config.data.height, config.data.width)
    sx, sy = config.data.width / W, config.data.height / H
    np.testing.assert_allclose(source.K[[0, 1], [0, 1]], [100.0 * sx, 90.0 * sy])


def test_an_image_folder(inputs, tmp_path):
    predict("--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["images"], "--fov-deg", 60,
            "--out", tmp_path / "pred")  # fmt: skip
    poses, _ = read_trajectory(tmp_path / "pred" / "trajectories" / "images-images.txt", fmt="kitti")
    assert poses.shape == (N, 4, 4)
    assert not (tmp_path / "pred" / "depth").exists() and not (tmp_path / "pred" / "videos").exists()


@pytest.fixture(scope="module")
def large_frames(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """The clip's frames at 80x160 (not the working size) in a folder, and their poses."""
    folder = tmp_path_factory.mktemp("large") / "frames"
    folder.mkdir()
    for i, image in enumerate(frames()):
        large = cv2.resize(image, (160, 80), interpolation=cv2.INTER_LINEAR)
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(large, cv2.COLOR_RGB2BGR))
    return folder, SyntheticSource(9, N, H, W).poses


def test_outputs_are_named_after_the_source_frames_at_the_inputs_size(inputs, large_frames, tmp_path):
    folder, poses = large_frames
    out = tmp_path / "pred"
    gt_file = write_trajectory(tmp_path / "gt.txt", poses)
    predict("--checkpoint", inputs["checkpoint"], "--data", "video", "--root", folder, "--fov-deg", 60,
            "--stride", 3, "--save-depth", "--gt", gt_file, "--out", out)  # fmt: skip
    kept = [f"{i:04d}" for i in range(0, N, 3)]
    depth = out / "depth" / "images-frames-every3"
    assert sorted(p.name for p in depth.glob("*_disp.npy")) == [f"{name}_disp.npy" for name in kept]
    _, config = load_model(inputs["checkpoint"])
    for name in (kept[0], kept[-1]):
        disparity = np.load(depth / f"{name}_disp.npy")
        assert disparity.shape == (80, 160)
        stored = cv2.imread(str(depth / f"{name}_depth.png"), cv2.IMREAD_UNCHANGED)
        assert stored.dtype == np.uint16 and stored.shape == (80, 160)
        _, expected = disp_to_depth(torch.from_numpy(disparity), config.loss.min_depth, config.loss.max_depth)
        np.testing.assert_allclose(stored / 256.0, expected.numpy(), atol=1 / 512 + 1e-6)
    lines = (out / "trajectories" / "images-frames-every3_frames.txt").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == len(kept) + 1
    assert [line.split()[:2] for line in lines[1:]] == [[str(k), name] for k, name in enumerate(kept)]
    np.testing.assert_allclose([float(line.split()[2]) for line in lines[1:]], np.arange(0, N, 3) / 10.0)
    est, _ = read_trajectory(out / "trajectories" / "images-frames-every3.txt", fmt="kitti")
    metrics = json.loads((out / "metrics.json").read_text())["images-frames-every3"]
    reference = np.linalg.inv(poses[0]) @ poses[::3]
    assert metrics["ate_m"] == pytest.approx(score_trajectory(reference, est)["ate_m"], rel=1e-9)


def test_gt_in_tum_format_is_matched_by_timestamp_and_depth_size_sets_the_maps(inputs, large_frames, tmp_path):
    folder, poses = large_frames
    stamps = np.arange(N) / 10.0  # an image folder's frames are 1/10 s apart
    tum = write_trajectory(tmp_path / "gt.tum", poses, "tum", stamps)
    kitti = write_trajectory(tmp_path / "gt.txt", poses)
    scores = []
    for gt, out in ((tum, tmp_path / "tum"), (kitti, tmp_path / "kitti")):
        predict("--checkpoint", inputs["checkpoint"], "--data", "video", "--root", folder, "--fov-deg", 60,
                "--stride", 2, "--gt", gt, "--out", out, "--save-depth", "--depth-size", "40x50")  # fmt: skip
        scores.append(json.loads((out / "metrics.json").read_text())["images-frames-every2"]["ate_m"])
    assert scores[0] == pytest.approx(scores[1], rel=1e-12)
    assert np.load(tmp_path / "tum" / "depth" / "images-frames-every2" / "0002_disp.npy").shape == (40, 50)
    short = write_trajectory(tmp_path / "short.txt", poses[:10])
    with pytest.raises(SystemExit) as caught:
        predict("--checkpoint", inputs["checkpoint"], "--data", "video", "--root", folder, "--fov-deg", 60,
                "--gt", short, "--out", tmp_path / "short")  # fmt: skip
    assert caught.value.code == 2


def test_synthetic_with_ground_truth_writes_the_evaluations_metrics(inputs, tmp_path, capsys):
    """On the synthetic scenes the default pose is the learned one, as the recipes evaluate it."""
    out = tmp_path / "pred"
    predict_at_defaults("--checkpoint", inputs["checkpoint"], "--data", "synthetic", "--preset", "smoke", "--out", out)
    stdout = capsys.readouterr().out
    assert "--pose refined" not in stdout and "two_stage-smoke |" in stdout
    metrics = json.loads((out / "metrics.json").read_text())
    (name,) = metrics
    est, _ = read_trajectory(out / "trajectories" / f"{name}.txt", fmt="kitti")
    gt, _ = read_trajectory(out / "trajectories" / f"{name}_gt.txt", fmt="kitti")
    assert est.shape == gt.shape and est.shape[0] == metrics[name]["num_poses"]
    expected = score_trajectory(gt, est)
    assert metrics[name]["ate_m"] == pytest.approx(expected["ate_m"], rel=1e-9)
    assert metrics[name]["t_rel_percent"] == pytest.approx(expected["t_rel_percent"], rel=1e-9)
    assert "RMSE" in stdout and name in stdout and "metrics.json" in stdout
    # the blind straight line beside it, on the same poses, in metrics.json and the table
    line = score_trajectory(gt, straight_line(gt))
    assert metrics[name][STRAIGHT_LINE]["ate_m"] == pytest.approx(line["ate_m"], rel=1e-9) != expected["ate_m"]
    assert f"| {STRAIGHT_LINE} | {line['ate_m']:.3f} |" in stdout
    for plot in ("topdown", "3d"):
        png_is_a_picture(out / "plots" / f"{name}_{plot}.png")


def _bad_checkpoints(folder: Path) -> dict[str, Path]:
    text = folder / "notes.pt"
    text.write_text("not a checkpoint\n")
    plain = folder / "plain.pt"
    torch.save({"weights": torch.zeros(3)}, plain)
    return {"text": text, "plain": plain}


@pytest.mark.parametrize(
    "change, says",
    [
        ({"--K": "1,2,3"}, "--K: expected four numbers"),
        ({"--K": "0,1,2,3"}, "--K: the focal lengths must be positive"),
        ({"--K": "1e30,1e30,1e30,1e30"}, "--K: expected pixel values up to 1e+06, got fx=1e+30"),
        ({"--K": "5e5,5e5,63.5,31.5"}, "video-clip: intrinsics fx=500000, fy=500000 (skew 0) exceed 100 times"),
        ({"--K": "100,90,900,31.5"}, "video-clip: the principal point (900, 31.5) lies more than a frame's size"),
        ({"--K": None}, "--data video needs the camera intrinsics"),
        ({"--fov-deg": "60"}, "--fov-deg: give one of --K, --calib and --fov-deg"),
        ({"--K": None, "--fov-deg": "200"}, "--fov-deg: expected an angle in (0, 180)"),
        ({"--K": None, "--calib": "missing.txt"}, "--calib: missing.txt is not a file"),
        ({"--data": "synthetic", "--root": None}, "--K: --data synthetic brings its own calibration"),
        ({"--checkpoint": "text"}, "--checkpoint: "),
        ({"--checkpoint": "plain"}, "--checkpoint: "),
        ({"--checkpoint": "absent.pt"}, "--checkpoint: absent.pt is not a file"),
        ({"--out": "file"}, "--out: "),
        ({"--out": "/proc/ltmvo_pred"}, "--out: cannot write /proc/ltmvo_pred: cannot write in /proc"),
        ({"--out": "p" * 300}, "is longer than the file system allows"),
        ({"--stride": "0"}, "--stride: expected a positive integer"),
        ({"--root": "file"}, "file: a text file, not a video"),
        ({"--depth-size": "64"}, "--depth-size: expected HEIGHTxWIDTH"),
        ({"--depth-size": "0x5"}, "--depth-size: expected HEIGHTxWIDTH"),
        ({"--gt": "missing.txt"}, "--gt: missing.txt is not a file"),
        ({"--data": "synthetic", "--root": None, "--K": None, "--gt": "file"}, "--gt: --data synthetic brings"),
        ({"--adapt-steps": "5"}, "--adapt-steps, --adapt-minutes and --adapt-lr set --adapt's budget"),
        ({"--adapt": True, "--adapt-steps": "0"}, "--adapt-steps: expected a positive number of steps"),
        ({"--adapt": True, "--adapt-minutes": "-2"}, "--adapt-minutes: expected a positive number"),
        ({"--adapt": True, "--adapt-lr": "0"}, "--adapt-lr: expected a positive learning rate"),
        ({"--camera-height": "-1.65"}, "--camera-height: expected the camera's height"),
        ({"--camera-height": "0"}, "--camera-height: expected the camera's height"),
    ],
)
def test_bad_flags_exit_2_with_one_line(inputs, tmp_path, monkeypatch, capsys, change, says):
    monkeypatch.chdir(tmp_path)
    bad = _bad_checkpoints(tmp_path)
    (tmp_path / "file").write_text("x")
    flags = {"--checkpoint": str(inputs["checkpoint"]), "--data": "video", "--root": str(inputs["video"])}
    flags |= {"--K": K_TEXT, "--out": "pred"} | change
    if flags["--checkpoint"] in bad:
        flags["--checkpoint"] = str(bad[flags["--checkpoint"]])
    argv = [item for flag, value in flags.items() if value is not None for item in (flag, value)]
    argv = [item for item in argv if item is not True]  # a switch: its flag alone
    with pytest.raises(SystemExit) as caught:
        predict(*argv)
    assert caught.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert says in err, err
    assert not (tmp_path / "pred").exists()


def test_an_earlier_prediction_is_kept_unless_overwrite(inputs, tmp_path, capsys):
    out = tmp_path / "pred"
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"], "--K", K_TEXT]
    predict(*argv, "--out", out, "--stride", 3, "--save-depth")
    assert len(list((out / "depth").rglob("*.npy"))) == N // 3
    capsys.readouterr()
    with pytest.raises(SystemExit) as caught:
        predict(*argv, "--out", out)
    assert caught.value.code == 2 and "holds an earlier" in capsys.readouterr().err
    predict(*argv, "--out", out, "--overwrite")
    assert not (out / "depth").exists()  # the earlier run's disparities do not stay beside this run's files
    assert read_trajectory(out / "trajectories" / "video-clip.txt", fmt="kitti")[0].shape == (N, 4, 4)


def test_a_tum_sequence_gives_a_tum_trajectory_with_its_timestamps(inputs, tmp_path):
    from envs.sources import TumRgbd
    from tests.envs.sources.test_sources_tum import write_tum

    folder = write_tum(tmp_path / "tum")
    out = tmp_path / "pred"
    predict("--checkpoint", inputs["checkpoint"], "--data", "tum", "--root", folder.parent, "--test", folder.name,
            "--out", out, "--stride", 1)  # fmt: skip
    source = TumRgbd(folder)
    poses, stamps = read_trajectory(out / "trajectories" / f"{source.name}.txt", fmt="tum")
    assert poses.shape == (len(source), 4, 4)
    np.testing.assert_allclose(stamps, source.timestamps, rtol=0, atol=1e-9)
    gt, _ = read_trajectory(out / "trajectories" / f"{source.name}_gt.txt", fmt="tum")
    assert json.loads((out / "metrics.json").read_text())[source.name]["num_poses"] == len(gt)


def test_camera_height_measures_every_step_on_the_road(inputs, tmp_path, capsys):
    """The same run with --camera-height: every step keeps its rotation and direction and gets its
    length in metres from the road, and metrics.json scores the metric trajectory."""
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "synthetic", "--preset", "smoke"]
    predict(*argv, "--out", tmp_path / "model-units")
    assert "scale is arbitrary (the model's unit)" in capsys.readouterr().out
    predict(*argv, "--out", tmp_path / "metres", "--camera-height", "1.65")
    assert "--camera-height 1.65 m: each step measured on the road" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "metres" / "metrics.json").read_text())
    (name,) = metrics
    depth_scale = metrics[name]["metric_scale"]["depth_scale"]
    assert math.isfinite(depth_scale) and depth_scale > 0
    units, _ = read_trajectory(tmp_path / "model-units" / "trajectories" / f"{name}.txt", fmt="kitti")
    metres, _ = read_trajectory(tmp_path / "metres" / "trajectories" / f"{name}.txt", fmt="kitti")
    steps_units, steps_metres = relative_poses(units), relative_poses(metres)
    np.testing.assert_allclose(steps_metres[:, :3, :3], steps_units[:, :3, :3], atol=1e-6)
    t_units, t_metres = steps_units[:, :3, 3], steps_metres[:, :3, 3]
    factors = np.linalg.norm(t_metres, axis=1) / np.linalg.norm(t_units, axis=1)
    np.testing.assert_allclose(t_metres, t_units * factors[:, None], rtol=1e-4, atol=1e-7)
    assert (factors > 0).all() and np.ptp(factors) > 0  # per step, not one factor
    gt, _ = read_trajectory(tmp_path / "metres" / "trajectories" / f"{name}_gt.txt", fmt="kitti")
    ratio = metrics[name]["metric_scale"]["path_length_ratio"]
    lengths = [np.linalg.norm(np.diff(p[:, :3, 3], axis=0), axis=1).sum() for p in (metres, gt)]
    assert ratio == pytest.approx(lengths[0] / lengths[1], rel=1e-6)


def test_without_stride_the_input_chooses_it_and_says_so(inputs, tmp_path, capsys):
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"], "--K", K_TEXT]
    argv += ["--pose", "learned"]
    run_main(lambda: main([*map(str, argv), "--out", str(tmp_path / "auto")]))
    err = capsys.readouterr().err
    line = next(line for line in err.splitlines() if "--stride not given" in line)
    stride = int(line.split("--stride not given: stride ")[1].split(" (")[0])
    poses, _ = read_trajectory(tmp_path / "auto" / "trajectories" / next(
        p.name for p in (tmp_path / "auto" / "trajectories").glob("*.txt") if not p.name.endswith("_frames.txt")
    ), fmt="kitti")  # fmt: skip
    assert poses.shape[0] == len(range(0, N, stride))
    run_main(lambda: main([*map(str, argv), "--out", str(tmp_path / "given"), "--stride", "2"]))
    assert "--stride not given" not in capsys.readouterr().err


def test_adapt_trains_on_the_input_and_writes_a_checkpoint_a_second_run_starts_from(inputs, tmp_path, capsys):
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"], "--K", K_TEXT]
    predict(*argv, "--out", tmp_path / "first", "--adapt", "--adapt-steps", "3")
    (adapted,) = (tmp_path / "first" / "adapted").glob("*.pt")
    loaded = load_model(adapted)[0].state_dict()
    original = load_model(inputs["checkpoint"])[0].state_dict()
    assert any(not torch.equal(loaded[key], original[key]) for key in original)  # the weights moved
    assert "adapted/" + adapted.name in capsys.readouterr().out
    # trained at the stride the input chose, which the checkpoint records and a second run keeps
    (first,) = [p.name for p in (tmp_path / "first" / "trajectories").glob("video-clip*.txt") if "_" not in p.name]
    stride = load_model(adapted)[1].data.stride
    assert first == ("video-clip.txt" if stride == 1 else f"video-clip-every{stride}.txt")
    predict("--checkpoint", adapted, *argv[2:], "--out", tmp_path / "second")
    assert (tmp_path / "second" / "trajectories" / first).is_file()


def test_adapt_trains_at_the_stride_the_input_chose(inputs, tmp_path, monkeypatch):
    from recipes.experiment import image_motion

    monkeypatch.setattr(
        image_motion, "choose_stride", lambda source, reference: image_motion.StrideChoice(2, reference, {})
    )
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"], "--K", K_TEXT]
    predict(*argv, "--out", tmp_path / "run", "--adapt", "--adapt-steps", "2")
    (adapted,) = (tmp_path / "run" / "adapted").glob("*.pt")
    assert load_model(adapted)[1].data.stride == 2
    assert (tmp_path / "run" / "trajectories" / "video-clip-every2.txt").is_file()


def test_pose_hybrid_streams_with_a_given_flow_net_and_says_where_the_geometry_served(inputs, tmp_path, capsys):
    from ltmvo.nn.flownet_decoder import FlowNetS
    from ltmvo.pretraining.checkpoint import save_pretrained

    config = experiment_preset("two_stage", "smoke")
    torch.manual_seed(0)
    flow = save_pretrained(
        tmp_path / "flownets.pt", FlowNetS.of_width(config.model.channel_scale), {"width": config.model.channel_scale}
    )
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", inputs["video"], "--K", K_TEXT]
    argv += ["--stride", 3, "--pose", "hybrid"]
    predict(*argv, "--flow-checkpoint", flow, "--out", tmp_path / "pred")
    out = capsys.readouterr().out
    assert "--pose hybrid: the geometry gave" in out and f"of {len(range(0, N, 3)) - 1} poses" in out
    poses, _ = read_trajectory(tmp_path / "pred" / "trajectories" / "video-clip-every3.txt", fmt="kitti")
    assert poses.shape == (len(range(0, N, 3)), 4, 4) and np.isfinite(poses).all()
    with pytest.raises(SystemExit) as caught:
        predict(*argv[:-2], "--flow-checkpoint", flow, "--out", tmp_path / "other")
    assert caught.value.code == 2 and "pass --pose hybrid too" in capsys.readouterr().err


def test_a_field_of_view_unlike_the_training_cameras_is_warned_about(inputs, tmp_path, capsys):
    argv = [
        "--checkpoint",
        str(inputs["checkpoint"]),
        "--data",
        "video",
        "--root",
        str(inputs["video"]),
        "--stride",
        "3",
        "--pose",
        "learned",
    ]
    run_main(lambda: main([*argv, "--fov-deg", "30", "--out", str(tmp_path / "narrow")]))
    assert "differs from the training camera's" in capsys.readouterr().err
    run_main(lambda: main([*argv, "--K", "74.2,122.9,63.5,31.5", "--out", str(tmp_path / "kitti-like")]))
    assert "differs from the training camera's" not in capsys.readouterr().err


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_predict_into_a_training_run_is_refused_even_with_overwrite_and_keeps_it(inputs, tmp_path, capsys):
    run = tmp_path / "run"
    (run / "stage1").mkdir(parents=True)
    (run / "config.yaml").write_text("name: two_stage\n")
    (run / "stage1.pt").write_bytes(inputs["checkpoint"].read_bytes())
    (run / "metrics.json").write_text('{"09": 1}\n')
    before = _files(run)
    argv = ["--checkpoint", run / "stage1.pt", "--data", "video", "--root", inputs["video"], "--K", K_TEXT]
    for extra in ([], ["--overwrite"]):
        with pytest.raises(SystemExit) as caught:
            predict(*argv, "--out", run, *extra)
        err = capsys.readouterr().err
        assert caught.value.code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"--out {run} holds a training run (config.yaml, stage1, stage1.pt)" in err
        assert "choose another --out" in err and "--resume" not in err
        assert _files(run) == before and sorted(p.name for p in run.iterdir()) == sorted([*before, "stage1"])


def test_a_failed_prediction_leaves_no_out_folder_and_an_earlier_one_whole(inputs, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    for image in sorted(inputs["images"].iterdir()):
        (broken / image.name).write_bytes(image.read_bytes())
    (broken / "0020.png").write_bytes(b"\x89PNG\r\n\x1a\n not the rest of a PNG")
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--fov-deg", 60]
    with pytest.raises(SystemExit) as caught:
        predict(*argv, "--root", broken, "--out", tmp_path / "new" / "pred", "--save-depth")
    assert caught.value.code == 2 and "0020.png" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
    out = tmp_path / "pred"
    predict(*argv, "--root", inputs["images"], "--out", out, "--stride", 3)
    before = _files(out)
    with pytest.raises(SystemExit):
        predict(*argv, "--root", broken, "--out", out, "--overwrite", "--save-depth")
    assert _files(out) == before and sorted(p.name for p in out.iterdir()) == ["plots", "trajectories"]


def test_a_video_too_short_for_the_stride_names_the_stride(inputs, tmp_path, capsys):
    video = tmp_path / "two.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (W, H))
    for image in frames()[:2]:
        writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    writer.release()
    argv = ["--checkpoint", inputs["checkpoint"], "--data", "video", "--root", video, "--K", K_TEXT]
    with pytest.raises(SystemExit) as caught:
        predict(*argv, "--stride", 2, "--out", tmp_path / "pred")
    err = capsys.readouterr().err
    assert caught.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert "an episode needs at least 2 frames, the source has 1 (a stride of 2 keeps one frame in 2" in err
    assert "of the 2 frames of video-two: a smaller --stride keeps more" in err
    assert not (tmp_path / "pred").exists()
    predict(*argv, "--stride", 1, "--out", tmp_path / "pred")
    assert (tmp_path / "pred" / "trajectories" / "video-two.txt").read_text().count("\n") == 2
