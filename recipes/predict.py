"""Run a trained checkpoint on your own frames: trajectory, plots, disparities, a video.

Without --checkpoint it runs the model that ships with the package (ltmvo.shipped: the tiny
two-stage model trained on the synthetic scenes, with its command, commit and scores beside it).
Streams every frame of the source through VOSequenceEnv with the checkpoint as a StreamingVO
agent (a progress bar with frames/s on stderr) and writes into --out:

    trajectories/<seq>.txt         the estimated camera-to-world poses (KITTI format; TUM format
                                   for TUM sources), and <seq>_gt.txt where ground truth exists
    trajectories/<seq>_frames.txt  per pose: its line, the source frame it belongs to and its time
    plots/<seq>_topdown.png        the path seen from above, and plots/<seq>_3d.png in 3-D (the
                                   estimate Sim(3)-aligned to the ground truth where it exists)
    depth/<seq>/<frame>_disp.npy   the depth net's disparity per frame, at the input's size or
                                   --depth-size HxW (--save-depth); <frame> names the source frame
                                   (its file's stem, else its index), whatever --stride skips;
                                   <frame>_disp.png colour-mapped, <frame>_depth.png uint16 x 256
    videos/<seq>.mp4               each frame beside the path so far (--video)
    metrics.json                   the evaluation's scores, where ground truth exists (--gt FILE:
                                   KITTI or TUM poses of a video's or folder's frames)

and with --rerun FILE.rrd a Rerun recording (pip install 'ltmvo[viz]'): every frame, its depth,
the camera poses as frustums, the path, and the ground truth's (recipes/experiment/rerun_log.py).

--data video takes a video file or a folder of PNG/JPEG images (sorted by name, one size), with
the camera's intrinsics given by exactly one of --K fx,fy,cx,cy (pixels of the stored frames),
--calib FILE (a KITTI calib.txt, its P2 row or that of --camera, labelled or two to four bare
rows of 12 numbers from P0 on; or an OpenCV YAML/XML file with camera_matrix or K) or --fov-deg.
KITTI, TUM and the synthetic scenes bring their own calibration and ground truth.

    python recipes/predict.py --data video --root clip.mp4 --K 718.9,718.9,607.2,185.2 --out pred
    python recipes/predict.py --checkpoint CKPT --data video --root clip.mp4 --K 718.9,718.9,607.2,185.2 --out pred
    python recipes/predict.py --checkpoint CKPT --data video --root frames/ --fov-deg 90 --save-depth --video
    python recipes/predict.py --checkpoint CKPT --data kitti_odometry --root KITTI --test 09 --out pred09
"""

from pathlib import Path

from recipes.experiment.cli import parse_recipe_args, recipe_parser, run_main, usage_error


def main(argv: list[str] | None = None) -> None:
    parser = recipe_parser(__doc__, config=False)
    parser.add_argument(
        "--checkpoint",
        type=str | None,
        default=None,
        help="an ltmvo checkpoint (.pt) or a Lightning .ckpt (default: the shipped tiny model, ltmvo.shipped)",
    )
    parser.add_argument(
        "--K", type=str | None, default=None, metavar="FX,FY,CX,CY", help="intrinsics in pixels (--data video)"
    )
    parser.add_argument(
        "--calib",
        type=str | None,
        default=None,
        metavar="FILE",
        help="KITTI calib.txt or OpenCV YAML/XML intrinsics (--data video)",
    )
    parser.add_argument(
        "--save-depth", action="store_true", help="write each frame's disparity (.npy, .png) and depth (16-bit .png)"
    )
    parser.add_argument(
        "--depth-size",
        type=str | None,
        default=None,
        metavar="HxW",
        help="size of the saved maps (default: the input's)",
    )
    parser.add_argument(
        "--gt",
        type=str | None,
        default=None,
        metavar="FILE",
        help="KITTI or TUM poses of the input's frames (--data video): scores the run into metrics.json",
    )
    parser.add_argument("--video", action="store_true", help="write an MP4 of each frame beside the path")
    rerun_help = "write a Rerun recording: frames, depth, camera frustums, the path and the ground truth's"
    parser.add_argument("--rerun", type=str | None, default=None, metavar="FILE.rrd", help=rerun_help)
    args, ns = parse_recipe_args(parser, "predict", argv)
    # imported once the command line is parsed, so that --help needs neither torch nor Lightning
    from ltmvo.errors import ArgumentError, CheckpointError
    from recipes.experiment.intrinsics import resolve_intrinsics

    if args.depth:
        usage_error("--depth: predict writes disparities with --save-depth; recipes/evaluate.py --depth scores them")
    try:
        intrinsics = resolve_intrinsics(args.data, K=ns.K, calib=ns.calib, fov_deg=args.fov_deg, camera=args.camera)
    except ArgumentError as error:
        usage_error(str(error))
    depth_size, gt = _depth_size(ns.depth_size), _gt_file(ns.gt, args.data)
    rerun_file = _rerun_file(ns.rerun)
    if ns.checkpoint is None:
        checkpoint = _shipped(args.quiet)
    else:
        checkpoint = Path(ns.checkpoint)
        if not checkpoint.is_file():
            usage_error(f"--checkpoint: {checkpoint} is not a file")

    from ltmvo.agent import StreamingVO
    from ltmvo.training.checkpoints import load_model
    from recipes.experiment.predict import (
        PREDICT_OUTPUTS,
        predict_sequence,
        predict_sources,
        working_data,
        write_metrics,
    )
    from recipes.experiment.rerun_log import RerunRecording
    from recipes.experiment.run_folder import open_run

    try:
        model, config = load_model(checkpoint)
    except CheckpointError as error:
        usage_error(f"--checkpoint: {error}")
    sources = predict_sources(args, working_data(args, config.data), intrinsics, gt)
    leftover = [f"{name}/" for name in PREDICT_OUTPUTS if (args.out / name).exists()]
    if leftover and not args.overwrite:
        usage_error(
            f"--out {args.out} holds an earlier prediction ({', '.join(leftover)}); pass --overwrite to replace it"
        )
    run = open_run(args.out, None, resume=False, overwrite=args.overwrite)
    recording = None if rerun_file is None else RerunRecording(rerun_file)
    finished = False
    try:
        if args.overwrite:
            for name in PREDICT_OUTPUTS:
                _remove_tree(run.path / name)
        agent = StreamingVO.from_model_and_config(model, config, device=args.device)
        depth_range = (config.loss.min_depth, config.loss.max_depth)
        depth = {"save_depth": ns.save_depth, "depth_size": depth_size, "depth_range": depth_range}
        outputs = {"video": ns.video, "quiet": args.quiet, "recording": recording}
        predictions = [
            predict_sequence(agent, source, run.path, method=config.name, **depth, **outputs) for source in sources
        ]
        metrics, table = write_metrics(run.path, predictions, config.name)
        finished = True
    finally:
        kept = None if recording is None else recording.close(keep=finished)
        run.release()
    written = [path for prediction in predictions for path in prediction.written]
    if kept is not None:
        written.append(kept)
    if metrics is not None:
        written.append(metrics)
    print(table or "(no ground truth: no metrics)")
    print(_summary(run.path, written))


def _depth_size(text: str | None) -> tuple[int, int] | None:
    """``--depth-size HxW`` as ``(H, W)``, else a usage error naming the flag."""
    if text is None:
        return None
    height, _, width = str(text).lower().partition("x")
    if not (height.strip().isdigit() and width.strip().isdigit() and int(height) > 0 and int(width) > 0):
        usage_error(f"--depth-size: expected HEIGHTxWIDTH in pixels, e.g. 370x1226, got {text!r}")
    return int(height), int(width)


def _gt_file(text: str | None, data: str) -> Path | None:
    """``--gt FILE``: a file, and for ``--data video`` only (the datasets bring their own)."""
    if text is None:
        return None
    if data != "video":
        usage_error(f"--gt: --data {data} brings its own ground truth (--gt is for --data video)")
    path = Path(text)
    if not path.is_file():
        usage_error(f"--gt: {path} is not a file")
    return path


def _rerun_file(text: str | None) -> Path | None:
    """``--rerun FILE.rrd``: rerun-sdk installed, a ``.rrd`` file in a folder that exists."""
    if text is None:
        return None
    from recipes.experiment.rerun_log import require_rerun

    missing = require_rerun()
    if missing:
        usage_error(missing)
    path = Path(text)
    if path.suffix != ".rrd" or path.is_dir():
        usage_error(f"--rerun: expected a .rrd file to write, got {path}")
    if not path.parent.is_dir():
        usage_error(f"--rerun: {path.parent} is not a folder")
    return path


def _shipped(quiet: bool) -> Path:
    """The shipped checkpoint, and on stderr a line on what it is (unless ``quiet``)."""
    import sys

    from ltmvo.errors import CheckpointError
    from ltmvo.shipped import provenance, shipped_checkpoint

    try:
        path, record = shipped_checkpoint(), provenance()
    except CheckpointError as error:
        usage_error(f"--checkpoint not given, and the shipped checkpoint cannot be used: {error}")
    if not quiet:
        print(
            f"--checkpoint not given: the shipped model ({record.get('preset')}, trained on the synthetic scenes "
            f"at commit {str(record.get('commit'))[:10]}; its provenance: {path.with_suffix('.json')})",
            file=sys.stderr,
        )
    return path


def _remove_tree(path: Path) -> None:
    import shutil

    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)


def _summary(out: Path, written: list[Path]) -> str:
    """The files this run wrote, relative to ``out``; a depth folder as its counts of files."""
    lines, folders = [], {}
    for path in written:
        relative = path.relative_to(out) if path.is_relative_to(out) else path  # --rerun FILE elsewhere
        if relative.parts[0] == "depth":
            counts = folders.setdefault(relative.parent, {})
            counts[path.suffix] = counts.get(path.suffix, 0) + 1
            if len(counts) == 1 and counts[path.suffix] == 1:
                lines.append(relative.parent)
        else:
            lines.append(relative)
    shown = []
    for entry in lines:
        if entry in folders:
            counts = ", ".join(f"{n} {suffix}" for suffix, n in folders[entry].items())
            shown.append(f"  {entry}/ ({counts})")
        else:
            shown.append(f"  {entry}")
    return f"Written in {out}/:\n" + "\n".join(shown)


if __name__ == "__main__":
    run_main(main)
