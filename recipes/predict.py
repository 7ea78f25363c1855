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

    adapted/<seq>.pt               the model adapted to the input (--adapt): --checkpoint of a
                                   later run starts from it; adapted/<seq>/ holds its CSV log

--adapt first trains the model on the input's own frames, self-supervised, with stage 1's losses
warped through the given K (ltmvo.training.adaptation): --adapt-steps (default 600) and/or
--adapt-minutes bound it; a bar with the loss goes to stderr. It is off by default: predict runs
the given weights as they are unless asked to train them. On the 2-core CPU 600 steps take about
4 minutes at 64x128 (README, "Real video").

The pose: --pose refined (the default on real frames) takes the pose net's answer for each frame
and refines it by photometric alignment of the previous frame to the new one through the model's
depth and the given K (ltmvo.pose_refinement): on real frames, which the shipped model never saw,
its translations follow the geometry rather than the image motion. On the synthetic scenes the
default is --pose learned, the pose net's own answer, as every evaluation of the recipes scores it.
--pose hybrid takes the motion from the essential matrix of learned flow (ltmvo.hybrid_pose).

Without --stride, real frames (not the synthetic scenes) are streamed at the stride their image
motion fits (recipes.experiment.image_motion, said on stderr), and --adapt trains on them at that
stride; the adapted checkpoint records it, so a run from it keeps it.

The trajectory's scale is the model's own unless --camera-height METRES gives the camera's height
above the road (KITTI: 1.65): each step is then measured in metres on the road, from the plane's
homography between the two frames with the pose's rotation and direction and the road's normal in
the model's depth (ltmvo.road_scale, recipes.experiment.metric_scale), and the depth is scaled by
the median ratio of those steps to the model's. With ground truth metrics.json scores the metric
trajectory ("metric_scale": path length ratio, per-frame scale error, ATE after SE(3)).

--rerun FILE.rrd writes a Rerun recording (pip install 'ltmvo[viz]'): every frame, its depth,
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
    python recipes/predict.py --data video --root clip.mp4 --K 718.9,718.9,607.2,185.2 --adapt --camera-height 1.65
"""

import math
import statistics
from dataclasses import replace
from pathlib import Path

from recipes.experiment.cli import parse_recipe_args, recipe_parser, run_main, usage_error

#: --adapt's default budget: steps, and the constant learning rate.
ADAPT_STEPS, ADAPT_LR = 600, 1e-3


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
    parser.add_argument(
        "--adapt",
        action="store_true",
        help="first train the model on the input's own frames, self-supervised (stage 1's losses through its K)",
    )
    parser.add_argument(
        "--adapt-steps", type=int | None, default=None, help=f"--adapt's optimiser steps (default {ADAPT_STEPS})"
    )
    parser.add_argument(
        "--adapt-minutes",
        type=float | None,
        default=None,
        help="--adapt's wall-clock limit (the first reached ends it)",
    )
    parser.add_argument("--adapt-lr", type=float, default=ADAPT_LR, help="--adapt's constant learning rate")
    parser.add_argument(
        "--pose",
        type=str,
        default=None,
        choices=("learned", "refined", "hybrid"),
        help="learned: the pose net's; refined (the default but on the synthetic scenes): the learned pose refined "
        "per frame by photometric alignment through the learned depth and K; hybrid: the essential matrix of "
        "learned flow, scaled by the learned depth",
    )
    parser.add_argument(
        "--flow-checkpoint",
        type=str | None,
        default=None,
        metavar="FILE",
        help="--pose hybrid's FlowNet-S (default: the procedural pretraining of the model's size, made on first use)",
    )
    parser.add_argument(
        "--camera-height",
        type=float | None,
        default=None,
        metavar="METRES",
        help="the camera's height above the road (KITTI: 1.65): scales trajectory and depth to metres",
    )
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
    budget = _adaptation_budget(ns) if ns.adapt else None
    if not ns.adapt and (ns.adapt_steps is not None or ns.adapt_minutes is not None or ns.adapt_lr != ADAPT_LR):
        usage_error("--adapt-steps, --adapt-minutes and --adapt-lr set --adapt's budget: pass --adapt too")
    if ns.pose is None:
        ns.pose = "learned" if args.data == "synthetic" else "refined"
    if ns.flow_checkpoint is not None and ns.pose != "hybrid":
        usage_error("--flow-checkpoint: the flow net is --pose hybrid's; pass --pose hybrid too")
    if ns.flow_checkpoint is not None and not Path(ns.flow_checkpoint).is_file():
        usage_error(f"--flow-checkpoint: {ns.flow_checkpoint} is not a file")
    if ns.camera_height is not None and not (math.isfinite(ns.camera_height) and 0 < ns.camera_height <= 100):
        usage_error(f"--camera-height: expected the camera's height above the road in metres, got {ns.camera_height}")
    rerun_file = _rerun_file(ns.rerun)
    if ns.checkpoint is None:
        checkpoint = _shipped(args.quiet)
    else:
        checkpoint = Path(ns.checkpoint)
        if not checkpoint.is_file():
            usage_error(f"--checkpoint: {checkpoint} is not a file")

    from ltmvo.checkpoints import load_model
    from recipes.experiment.predict import predict_sources, working_data
    from recipes.experiment.rerun_log import RerunRecording

    try:
        model, config = load_model(checkpoint)
    except CheckpointError as error:
        usage_error(f"--checkpoint: {error}")
    data, auto_stride = working_data(args, config.data), _chooses_stride(args, config)
    sources = predict_sources(args, replace(data, stride=1) if auto_stride else data, intrinsics, gt)
    # each source's stride: --adapt trains at it, and the adapted checkpoint records it
    strides = [data.stride] * len(sources)
    if auto_stride:
        from envs.sources import Strided
        from recipes.experiment.image_motion import training_motion

        sources = _strided_to_fit(sources, training_motion(config.data), args.quiet)
        strides = [source.stride if isinstance(source, Strided) else 1 for source in sources]
    if args.data != "synthetic":
        from recipes.experiment.field_of_view import field_of_view_warning

        for source in sources:
            warning = field_of_view_warning(
                source.K, source.image_size, trained_on_synthetic=config.data.source == "synthetic"
            )
            if warning is not None:
                _note(f"{source.name}: {warning}", args.quiet)
    recording = None if rerun_file is None else RerunRecording(rerun_file)
    try:
        metrics, table, notes, adapted, predictions, run, stage = _predict(
            args, ns, config, checkpoint, model, sources, data, strides, budget, depth_size, recording
        )
    except BaseException:
        if recording is not None:
            recording.close(keep=False)
        raise
    kept = None if recording is None else recording.close(keep=True)
    written = [run.path / path.relative_to(stage) for path in adapted]
    written += [run.path / path.relative_to(stage) for prediction in predictions for path in prediction.written]
    if kept is not None:
        written.append(kept)
    if metrics is not None:
        written.append(run.path / metrics.relative_to(stage))
    print(table or "(no ground truth: no metrics)")
    print("\n".join(["Notes:", *(f"  {line}" for line in notes)]))
    print(_summary(run.path, written))


def _predict(args, ns, config, checkpoint, model, sources, data, strides, budget, depth_size, recording):
    """Adapt (``--adapt``), scale (``--camera-height``) and stream every source into a staging folder
    that replaces ``--out``'s prediction once all of it is written; ``strides``: each source's."""
    from ltmvo.agent import StreamingVO
    from ltmvo.checkpoints import load_model
    from ltmvo.hybrid_pose import HybridVO
    from ltmvo.pose_refinement import RefinedVO, RefinementConfig
    from recipes.experiment.adapt import adapt_to_source
    from recipes.experiment.metric_scale import RoadStream
    from recipes.experiment.predict import PREDICT_OUTPUTS, predict_sequence, write_metrics
    from recipes.experiment.run_folder import open_output

    flownet = _flownet(config, ns.flow_checkpoint, args.quiet) if ns.pose == "hybrid" else None
    # written beside an earlier prediction and swapped in at the end: a failed run changes nothing
    with open_output(args.out, PREDICT_OUTPUTS, overwrite=args.overwrite, what="prediction") as (run, stage):
        depth_range = (config.loss.min_depth, config.loss.max_depth)
        depth = {"save_depth": ns.save_depth, "depth_size": depth_size, "depth_range": depth_range}
        predictions, adapted, notes = [], [], []
        method = config.name if ns.pose == "learned" else f"{config.name}-{ns.pose}"
        refinement = RefinementConfig(alpha=config.loss.alpha, norm=config.loss.norm)
        for source, stride in zip(sources, strides, strict=True):
            streamed = model
            if budget is not None:
                streamed = load_model(checkpoint)[0] if len(sources) > 1 else model
                adapted.append(
                    # trained on the input from now on: its config names it, so a later run keeps its stride
                    adapt_to_source(
                        streamed,
                        replace(config, data=replace(data, stride=stride)),
                        source,
                        stage,
                        budget,
                        args.trainer,
                        adapted_from=checkpoint,
                    )
                )
                streamed.eval()
            road = None
            if ns.camera_height is not None:
                road = RoadStream(source, ns.camera_height, depth_range)
            agent = StreamingVO.from_model_and_config(streamed, config, device=args.device)
            if flownet is not None:
                agent = HybridVO(agent, flownet, depth_range)
            elif ns.pose == "refined":
                agent = RefinedVO(agent, depth_range, refinement)
            outputs = {"video": ns.video, "quiet": args.quiet, "recording": recording, "road": road}
            predictions.append(predict_sequence(agent, source, stage, method=method, **depth, **outputs))
            if road is not None:
                notes.append(road.describe(source.name))
            else:
                notes.append(
                    f"{source.name}: the trajectory's and the depth's scale is arbitrary (the model's unit); "
                    "--camera-height METRES makes them metric"
                )
            if flownet is not None:
                notes.append(_hybrid_summary(source.name, agent.statuses))
            elif ns.pose == "refined":
                notes.append(_refined_summary(source.name, agent.errors))
        metrics, table = write_metrics(stage, predictions, method)
    return metrics, table, notes, adapted, predictions, run, stage


def _adaptation_budget(ns: object):
    """``--adapt``'s budget (:class:`~ltmvo.training.adaptation.AdaptationBudget`) from
    ``--adapt-steps``, ``--adapt-minutes`` and ``--adapt-lr``; a usage error naming the flag for a
    bad value."""
    from ltmvo.training.adaptation import AdaptationBudget

    steps, minutes, lr = ns.adapt_steps, ns.adapt_minutes, ns.adapt_lr
    if steps is not None and steps < 1:
        usage_error(f"--adapt-steps: expected a positive number of steps, got {steps}")
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        usage_error(f"--adapt-minutes: expected a positive number of minutes, got {minutes}")
    if not (math.isfinite(lr) and lr > 0):
        usage_error(f"--adapt-lr: expected a positive learning rate, got {lr}")
    return AdaptationBudget(steps=ADAPT_STEPS if steps is None and minutes is None else steps, minutes=minutes, lr=lr)


def _flownet(config, path: str | None, quiet: bool):
    """--pose hybrid's FlowNet-S at the model's width: ``path``, else the procedural pretraining of
    the model's size preset (:func:`ltmvo.pretraining.resolve_pose_init`; trained once, minutes on a
    CPU, then read from the cache)."""
    from ltmvo.nn.flownet_decoder import FlowNetS, load_flownets_weights
    from ltmvo.nn.weights import WeightsError
    from ltmvo.pretraining import PROCEDURAL, resolve_pose_init

    if path is None:
        model = replace(config.model, pose_init=PROCEDURAL)
        _note("--pose hybrid: the flow net is the procedural pretraining (trained on first use)", quiet)
        path = resolve_pose_init(model, config.data.height, config.data.width, progress=not quiet)
    flownet = FlowNetS.of_width(config.model.channel_scale)
    try:
        load_flownets_weights(flownet, path)
    except (WeightsError, FileNotFoundError) as error:
        usage_error(f"--flow-checkpoint: {error}")
    return flownet


def _refined_summary(name: str, errors: list[tuple[float, float]]) -> str:
    """The photometric error of the learned and the refined poses, medians over the frames."""
    if not errors:
        return f"{name}: --pose refined: no frame pair"
    initial, final = (statistics.median(column) for column in zip(*errors))
    return (
        f"{name}: --pose refined: the alignment error per frame pair {initial:.4f} with the learned pose, "
        f"{final:.4f} refined (medians of {len(errors)})"
    )


def _hybrid_summary(name: str, statuses: list[str]) -> str:
    """How many poses came from the geometry, and why the others are the learned ones."""
    from collections import Counter

    fallbacks = Counter(status for status in statuses if status != "ok")
    why = ", ".join(f"{status} {count}" for status, count in sorted(fallbacks.items()))
    learned = f"; the learned pose for {fallbacks.total()} ({why})" if fallbacks else ""
    return f"{name}: --pose hybrid: the geometry gave {statuses.count('ok')} of {len(statuses)} poses{learned}"


def _chooses_stride(args, config) -> bool:
    """Whether the stride follows the input: no ``--stride``, real frames (not the synthetic scenes)
    and a model trained on the synthetic scenes (whose image motion is the reference). ``--adapt``
    then trains on the input at that stride; a model adapted before keeps the stride it learnt."""
    return "stride" not in args.overrides["data"] and args.data != "synthetic" and config.data.source == "synthetic"


def _strided_to_fit(sources, reference_px: float, quiet: bool):
    """Each source at the stride :func:`~recipes.experiment.image_motion.choose_stride` picks, said on stderr."""
    from envs.sources import Strided
    from recipes.experiment.image_motion import choose_stride

    fitted = []
    for source in sources:
        choice = choose_stride(source, reference_px)
        _note(f"{source.name}: {choice.describe()}", quiet)
        fitted.append(
            source if choice.stride == 1 else Strided(source, choice.stride, name=f"{source.name}-every{choice.stride}")
        )
    return fitted


def _note(line: str, quiet: bool) -> None:
    import sys

    if not quiet:
        print(line, file=sys.stderr)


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
