"""Command line: evaluate trajectory files, print the paper's table and evo's statistics.

    python -m ltmvo.evaluation GT EST [EST ...] [--format kitti|tum] [--align sim3] [--sync tum|evo]
        [--stride N] [--delta 1 --delta-unit f|m] [--json FILE] [--save-results DIR] [--plot out.png]

The format is detected from each file (12 numbers a line: KITTI, 8: TUM) unless ``--format``
says it. KITTI files are matched by line (same number of poses; ``--stride N`` keeps every N-th
ground-truth pose, for an estimate of every N-th frame, and an error names the stride that a
count fits); TUM files are associated by timestamp (``--sync``). Each estimate gets the scores of
:func:`~ltmvo.evaluation.scoring.score_trajectory` (ATE, the KITTI devkit's relative errors on
KITTI files), evo's APE statistics and evo's RPE. ``--json`` writes ``{sequence: {method:
scores + "ape", "rpe", "sync"}}``; ``--save-results`` writes the zip files ``evo_res`` reads.

Exit status: 0 on success, 2 on bad input, with one line that names the file and line or the flag.
Only argparse is imported before the arguments are parsed: ``--help`` needs neither numpy, evo
nor torch.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: As :data:`ltmvo.evaluation.metrics.ALIGN_MODES` (spelt out: the parser imports no numpy).
ALIGN_CHOICES = ("none", "se3", "scale", "sim3")
SYNC_CHOICES = ("tum", "evo")
_SYNC_RULES = {
    "tum": "TUM associate.py: one-to-one, closest first, |dt| < {max_diff:g} s",
    "evo": "evo associate_trajectories: nearest neighbour, |dt| <= {max_diff:g} s",
}


def _float(text: str, *, positive: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or (positive and value <= 0):
        raise argparse.ArgumentTypeError(f"expected a {'positive ' if positive else ''}finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    return _float(text, positive=True)


def _finite(text: str) -> float:
    return _float(text, positive=False)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m ltmvo.evaluation",
        description="ATE, KITTI relative errors and evo's APE/RPE statistics of estimated trajectories.",
    )
    parser.add_argument("gt", type=Path, help="ground-truth trajectory file")
    parser.add_argument("est", type=Path, nargs="+", help="estimated trajectory file(s)")
    parser.add_argument(
        "--format", choices=("kitti", "tum"), help="file format (default: detected, 12 numbers a line KITTI, 8 TUM)"
    )
    parser.add_argument(
        "--align", choices=ALIGN_CHOICES, default="sim3", help="alignment of each estimate (default sim3, monocular)"
    )
    parser.add_argument("--names", nargs="+", help="method names, one per EST (default: file stems)")
    parser.add_argument("--sequence", help="sequence name for the table (default: the GT file stem)")
    parser.add_argument(
        "--lengths",
        type=_positive,
        nargs="+",
        help="relative-error segment lengths in m (default: KITTI's 100..800 on paths over 100 m, else 10..80 %% "
        "of the path; TUM files: none)",
    )
    parser.add_argument("--step", type=_positive_int, default=10, help="frames between segment starts (default 10)")
    parser.add_argument(
        "--stride",
        type=_positive_int,
        default=1,
        help="KITTI files: score against every N-th ground-truth pose, from the first, for an estimate of "
        "every N-th frame (default 1)",
    )
    parser.add_argument(
        "--sync",
        choices=SYNC_CHOICES,
        help="timestamp association of TUM files: the TUM benchmark's associate.py (default) or evo's",
    )
    parser.add_argument(
        "--max-diff", type=_positive, help="association tolerance in s (default: 0.02 with --sync tum, 0.01 with evo)"
    )
    parser.add_argument("--offset", type=_finite, default=0.0, help="time offset added to EST stamps in s (TUM)")
    parser.add_argument(
        "--delta", type=_positive, default=1.0, help="RPE: distance between poses of a pair (default 1)"
    )
    parser.add_argument(
        "--delta-unit", choices=("f", "m"), default="f", help="RPE: unit of --delta, frames or metres (default f)"
    )
    parser.add_argument("--plot", type=Path, help="write a top-down trajectory plot (PNG)")
    parser.add_argument("--plot-errors", type=Path, help="write a per-length relative error plot (PNG, KITTI)")
    parser.add_argument("--json", type=Path, help="also write the scores as JSON")
    parser.add_argument("--markdown", type=Path, help="also write the table as Markdown")
    parser.add_argument(
        "--save-results", type=Path, metavar="DIR", help="write DIR/<name>_ape.zip and _rpe.zip for evo_res"
    )
    return parser


def _check_args(args: argparse.Namespace) -> list[str]:
    names = args.names or [path.stem for path in args.est]
    if len(names) != len(args.est):
        raise ValueError(f"--names: got {len(names)} names for {len(args.est)} estimates")
    if len(set(names)) != len(names):
        raise ValueError(f"--names: method names must differ, got {names}")
    if args.delta_unit == "f" and args.delta != int(args.delta):
        raise ValueError(f"--delta: a whole number of frames with --delta-unit f, got {args.delta:g}")
    return names


def _check_outputs(args: argparse.Namespace) -> None:
    """Refuse, before any computation, an output flag whose file or folder cannot be written."""
    from ltmvo.files import unwritable

    outputs = {"--plot": args.plot, "--plot-errors": args.plot_errors, "--json": args.json, "--markdown": args.markdown}
    for flag, path in [*outputs.items(), ("--save-results", args.save_results)]:
        reason = None if path is None else unwritable(path, folder=flag == "--save-results")
        if reason is not None:
            raise ValueError(f"{flag}: cannot write {path}: {reason}")


def _formats(args: argparse.Namespace) -> str:
    """The format of all files: ``--format``, or the one detected in every file."""
    from ltmvo.errors import DataError
    from ltmvo.evaluation.trajectory import detect_format

    if args.format:
        return args.format
    fmt = detect_format(args.gt)
    for path in args.est:
        other = detect_format(path)
        if other != fmt:
            raise DataError(f"{path}: a {other.upper()} file, but {args.gt} is a {fmt.upper()} file")
    return fmt


def run(args: argparse.Namespace) -> str:
    """Evaluate as ``args`` says, write the requested files, and return what is printed."""
    names = _check_args(args)
    _check_outputs(args)
    fmt = _formats(args)
    if fmt == "kitti" and (args.sync or args.max_diff or args.offset):
        raise ValueError("--sync, --max-diff, --offset: KITTI files have no timestamps (they are matched by line)")
    if args.plot_errors and fmt != "kitti":
        raise ValueError("--plot-errors: relative errors are computed for KITTI files only")
    if args.stride > 1 and fmt != "kitti":
        raise ValueError("--stride: TUM files are associated by timestamp; a subsampled estimate needs no stride")

    from ltmvo.errors import DataError
    from ltmvo.evaluation.evo_stats import ape_result, rpe_results, rpe_statistics, save_result, statistics
    from ltmvo.evaluation.metrics import align_trajectory, kitti_relative_errors
    from ltmvo.evaluation.results import ResultRow, results_markdown, write_results_json, write_results_markdown
    from ltmvo.evaluation.scoring import score_trajectory
    from ltmvo.evaluation.trajectory import SYNC_MAX_DIFF, associate, read_trajectory

    sequence = args.sequence or args.gt.stem
    sync = args.sync or "tum"
    max_diff = args.max_diff or SYNC_MAX_DIFF[sync]
    lengths = args.lengths or ("auto" if fmt == "kitti" else None)
    gt, gt_stamps = read_trajectory(args.gt, fmt, sort=True)
    gt = gt[:: args.stride]  # frames 0, N, 2N, ...: what a run with --stride N estimates
    rows, entries, aligned, per_length, details = [], {}, {}, {}, []
    for name, path in zip(names, args.est):
        est, est_stamps = read_trajectory(path, fmt, sort=True)
        if fmt == "tum":
            idx_gt, idx_est = associate(gt_stamps, est_stamps, max_diff, args.offset, method=sync)
            rule = _SYNC_RULES[sync].format(max_diff=max_diff)
            matching = {"method": sync, "max_diff_s": max_diff, "offset_s": args.offset, "pairs": int(idx_gt.size)}
            details.append(f"{name}: {idx_gt.size} pairs of {len(est)} poses, --sync {sync} ({rule})")
            if idx_gt.size < 3:
                raise DataError(f"{path}: only {idx_gt.size} poses match {args.gt} (--sync {sync}, {max_diff:g} s)")
            ref, matched, stamps = gt[idx_gt], est[idx_est], est_stamps[idx_est]
        else:
            if est.shape[0] != gt.shape[0]:
                raise DataError(_count_mismatch(path, est.shape[0], args.gt, gt.shape[0] * args.stride, args.stride))
            ref, matched, stamps = gt, est, None
            matching = {"method": "index", "pairs": int(gt.shape[0])}
            details.append(f"{name}: {gt.shape[0]} poses matched by line")
        try:
            moved, alignment = align_trajectory(ref, matched, align=args.align)
        except DataError as error:  # e.g. an estimate that never moves
            raise DataError(f"{path}: {error}") from None
        scores = score_trajectory(ref, matched, align=args.align, lengths=lengths, step=args.step)
        ape_zip = ape_result(ref, moved, stamps=stamps)
        ape = statistics(ape_zip.stats)
        rpe_zips = rpe_results(ref, moved, delta=args.delta, delta_unit=args.delta_unit)
        rpe = rpe_statistics(rpe_zips, delta=args.delta, delta_unit=args.delta_unit)
        entries[name] = {**scores, "ape": ape, "rpe": rpe, "sync": matching}
        rows.append(ResultRow.from_scores(name, sequence, scores))
        details.extend(_statistics_lines(args.align, scores, ape, rpe))
        if args.save_results:
            save_result(args.save_results / f"{name}_ape.zip", ape_zip)
            save_result(args.save_results / f"{name}_rpe.zip", rpe_zips["translation_m"])
        # The whole estimate is drawn, moved by the alignment found on the matched poses.
        aligned[f"{name} ({args.align})"] = alignment.apply(est)
        if args.plot_errors:
            per_length[name] = kitti_relative_errors(ref, moved, lengths=scores["lengths_m"], step=args.step)
    if args.plot:
        from ltmvo.evaluation.plots import plot_trajectories  # matplotlib only when plotting

        plot_trajectories(args.plot, gt, aligned, plane="xz" if fmt == "kitti" else "xy", title=sequence)
    if args.plot_errors:
        from ltmvo.evaluation.plots import plot_errors_per_length

        plot_errors_per_length(args.plot_errors, per_length, title=sequence)
    if args.json:
        write_results_json(args.json, {sequence: entries})
    if args.markdown:
        write_results_markdown(args.markdown, rows)
    return results_markdown(rows) + "\n" + "\n".join(details) + "\n"


def stride_of(n_est: int, n_gt: int) -> int | None:
    """The stride N > 1 for which every N-th of ``n_gt`` frames, from the first, gives ``n_est``
    poses (the smallest, where several do), or None."""
    if n_est < 2:
        return None
    for stride in range(2, n_gt // (n_est - 1) + 1):
        if -(-n_gt // stride) == n_est:
            return stride
    return None


def _every(stride: int) -> str:
    """``"every third frame"`` and the like."""
    ordinal = {2: "second", 3: "third", 4: "fourth", 5: "fifth"}.get(stride, f"{stride}th")
    return f"every {ordinal} frame"


def _count_mismatch(path: Path, n_est: int, gt_path: Path, n_gt: int, stride: int) -> str:
    """The error for KITTI files of different lengths, with the stride that would match them."""
    given = f" ({-(-n_gt // stride)} at --stride {stride})" if stride > 1 else ""
    text = f"{path}: {n_est} poses, but {gt_path} has {n_gt}{given} (KITTI files match by line)"
    guess = stride_of(n_est, n_gt)
    if guess is not None and guess != stride:
        text += f"; the estimate seems to take {_every(guess)}: pass --stride {guess}"
    return text


def _stats(stats: dict[str, float]) -> str:
    return "  ".join(f"{key} {stats[key]:.6g}" for key in ("rmse", "mean", "median", "std", "min", "max", "sse"))


def _statistics_lines(align: str, scores: dict[str, Any], ape: dict[str, Any], rpe: dict[str, Any]) -> list[str]:
    """evo's statistics and the devkit's relative errors of one estimate, as printed."""
    delta = f"delta {rpe['delta']:g} {rpe['delta_unit']}"
    lines = [
        f"  alignment {align}",
        f"  APE translation (m):        {_stats(ape)}",
        f"  RPE translation (m), {delta}: {_stats(rpe['translation_m'])}",
        f"  RPE rotation (deg), {delta}:  {_stats(rpe['rotation_deg'])}",
    ]
    if scores["lengths_m"]:
        listed = ", ".join(f"{v:g}" for v in scores["lengths_m"])
        lines.append(
            f"  KITTI relative errors over {listed} m ({scores['num_segments']} segments): "
            f"{scores['t_rel_percent']:.4g} %, {scores['r_rel_deg_per_m']:.4g} deg/m "
            f"= {100.0 * scores['r_rel_deg_per_m']:.4g} deg/100 m"
        )
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    from ltmvo.errors import LtmvoError

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            text = run(args)
        except (LtmvoError, ValueError, OSError) as exc:
            _print_warnings(caught)
            print(f"error: {exc}", file=sys.stderr)
            return 2
    _print_warnings(caught)
    sys.stdout.write(text)
    return 0


def _print_warnings(caught: list[warnings.WarningMessage]) -> None:
    for warning in dict.fromkeys(str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)):
        print(f"warning: {warning}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
