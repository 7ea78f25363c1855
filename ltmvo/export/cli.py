"""``python -m ltmvo.export [CKPT] --format onnx|torchscript --out FILE``: write a checkpoint's streaming step.

Without ``CKPT`` it exports the model that ships with the package (:mod:`ltmvo.shipped`), and says
so on stderr.

A bad argument (a file that is not a VO checkpoint, an unknown format, an output that cannot be
written) ends with one line on stderr that names it, and exit status 2; nothing is written then.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn

from ltmvo.checkpoints import CheckpointError, load_model
from ltmvo.export.formats import FORMATS, ExportError, export_step
from ltmvo.files import unwritable

__all__ = ["main"]

PROG = "python -m ltmvo.export"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="Write a VO checkpoint's streaming step (encoders, recurrent cells, their state as "
        "explicit inputs and outputs) as an ONNX or TorchScript file.",
    )
    parser.add_argument(
        "checkpoint",
        metavar="CKPT",
        nargs="?",
        help="an ltmvo checkpoint (.pt) or a Lightning .ckpt of an ltmvo system (default: the shipped tiny model)",
    )
    parser.add_argument("--format", required=True, help=f"one of: {', '.join(FORMATS)}")
    parser.add_argument("--out", required=True, type=Path, help="the file to write")
    return parser


def _shipped(parser: argparse.ArgumentParser) -> Path:
    """The shipped checkpoint, named on stderr; a usage error where it cannot be used."""
    from ltmvo.shipped import shipped_checkpoint

    try:
        path = shipped_checkpoint()
    except CheckpointError as error:
        parser.error(f"CKPT not given, and the shipped checkpoint cannot be used: {error}")
    print(f"CKPT not given: exporting the shipped model, {path}", file=sys.stderr)
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit status (0, or 1 when the export itself fails)."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.format not in FORMATS:
        parser.error(f"--format: expected one of {', '.join(FORMATS)}, got {args.format!r}")
    reason = unwritable(args.out)
    if reason is not None:
        parser.error(f"--out: cannot write {args.out}: {reason}")
    if args.format == "onnx":
        try:
            import onnx  # noqa: F401
        except ImportError:
            parser.error("--format onnx: needs the package onnx (pip install 'ltmvo[export]')")

    checkpoint = args.checkpoint or _shipped(parser)
    try:
        model, config = load_model(checkpoint)
    except CheckpointError as error:
        parser.error(f"CKPT: {error}")
    size = (config.data.height, config.data.width)
    try:
        path = export_step(model, args.out, args.format, image_size=size, snippet_length=config.data.snippet_length)
    except OSError as error:
        parser.error(f"--out: cannot write {args.out}: {error.strerror or error}")
    except (ExportError, RuntimeError) as error:
        print(f"{PROG}: error: the export failed: {str(error).strip().splitlines()[0]}", file=sys.stderr)
        return 1
    print(
        f"wrote {path}: the {config.model.pose_net} step as {args.format}, frames 1x3x{size[0]}x{size[1]}, "
        f"snippet length {config.data.snippet_length}"
    )
    return 0
