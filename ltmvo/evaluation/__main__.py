"""Command line: evaluate trajectory files and print the paper's table.

    python -m ltmvo.evaluation GT EST [EST ...] [--format kitti|tum] [--align sim3] [--plot out.png]

KITTI files are matched by index (same number of lines) and get ATE plus the KITTI relative
errors; TUM files are associated by timestamp and get the ATE only (the paper reports RMSE on TUM).
Exit status: 0 on success, 2 on bad input (the message names the file and line).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from ltmvo.errors import LtmvoError
from ltmvo.evaluation.metrics import ALIGN_MODES, KITTI_LENGTHS, align_trajectory, ate, kitti_relative_errors
from ltmvo.evaluation.results import ResultRow, results_markdown, write_results_json, write_results_markdown
from ltmvo.evaluation.trajectory import associate, read_trajectory


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m ltmvo.evaluation",
        description="ATE RMSE after alignment and KITTI relative errors of estimated trajectories.",
    )
    parser.add_argument("gt", type=Path, help="ground-truth trajectory file")
    parser.add_argument("est", type=Path, nargs="+", help="estimated trajectory file(s)")
    parser.add_argument("--format", choices=("kitti", "tum"), default="kitti", help="file format (default kitti)")
    parser.add_argument(
        "--align", choices=ALIGN_MODES, default="sim3", help="alignment of each estimate (default sim3, monocular)"
    )
    parser.add_argument("--names", nargs="+", help="method names, one per EST (default: file stems)")
    parser.add_argument("--sequence", help="sequence name for the table (default: the GT file stem)")
    parser.add_argument(
        "--lengths",
        type=float,
        nargs="+",
        default=list(KITTI_LENGTHS),
        help="relative-error segment lengths in m (default KITTI's 100..800; others are not KITTI figures)",
    )
    parser.add_argument("--step", type=int, default=10, help="frames between segment starts (default 10)")
    parser.add_argument("--max-diff", type=float, default=0.02, help="TUM association tolerance in s (default 0.02)")
    parser.add_argument("--offset", type=float, default=0.0, help="time offset added to EST stamps in s (TUM)")
    parser.add_argument("--plot", type=Path, help="write a top-down trajectory plot (PNG)")
    parser.add_argument("--plot-errors", type=Path, help="write a per-length relative error plot (PNG, KITTI)")
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    parser.add_argument("--markdown", type=Path, help="also write the table as Markdown")
    return parser


def run(args: argparse.Namespace) -> str:
    """Evaluate as ``args`` says, write the requested files, and return the Markdown table."""
    names = args.names or [path.stem for path in args.est]
    if len(names) != len(args.est):
        raise ValueError(f"--names: got {len(names)} names for {len(args.est)} estimates")
    if len(set(names)) != len(names):
        raise ValueError(f"--names: method names must differ, got {names}")
    if args.plot_errors and args.format != "kitti":
        raise ValueError("--plot-errors: relative errors are computed for KITTI files only")
    sequence = args.sequence or args.gt.stem
    gt, gt_stamps = read_trajectory(args.gt, args.format)
    rows: list[ResultRow] = []
    aligned = {}
    per_length = {}
    for name, path in zip(names, args.est):
        est, est_stamps = read_trajectory(path, args.format)
        if args.format == "tum":
            idx_gt, idx_est = associate(gt_stamps, est_stamps, max_diff=args.max_diff, offset=args.offset)
            if idx_gt.size < 3:
                raise LtmvoError(f"{path}: only {idx_gt.size} poses match {args.gt} within {args.max_diff} s")
            ref, matched, relative = gt[idx_gt], est[idx_est], None
        else:
            if est.shape[0] != gt.shape[0]:
                raise LtmvoError(
                    f"{path}: {est.shape[0]} poses, but {args.gt} has {gt.shape[0]} (KITTI files match by line)"
                )
            ref, matched = gt, est
            relative = kitti_relative_errors(gt, est, align=args.align, lengths=args.lengths, step=args.step)
            per_length[name] = relative
        rmse = ate(ref, matched, align=args.align)
        row = ResultRow.from_metrics(name, sequence, rmse, relative, align=args.align, num_poses=ref.shape[0])
        # The whole estimate is drawn, moved by the alignment found on the matched poses.
        _, alignment = align_trajectory(ref, matched, align=args.align)
        rows.append(row)
        aligned[f"{name} ({args.align})"] = alignment.apply(est)
    if args.plot:
        from ltmvo.evaluation.plots import plot_trajectories  # matplotlib only when plotting

        plot_trajectories(args.plot, gt, aligned, plane="xz" if args.format == "kitti" else "xy", title=sequence)
    if args.plot_errors:
        from ltmvo.evaluation.plots import plot_errors_per_length

        plot_errors_per_length(args.plot_errors, per_length, title=sequence)
    if args.json:
        write_results_json(args.json, rows)
    if args.markdown:
        write_results_markdown(args.markdown, rows)
    return results_markdown(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        table = run(args)
    except (LtmvoError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
