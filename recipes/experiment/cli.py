"""The recipes' common command line.

Every recipe takes the same options (``--data``, ``--root``, ``--train``/``--test``, ``--preset``,
``--out``, ``--accelerator``/``--devices``/``--strategy``, ``--seed``, ``--resume``, ``--init``,
``--pose-init``, ``--quiet``);
a recipe may add its own before parsing.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

__all__ = ["DATA_KINDS", "RecipeArgs", "recipe_parser", "parse_recipe_args"]

DATA_KINDS = ("synthetic", "kitti_odometry", "kitti_raw", "tum", "video")


@dataclass(frozen=True)
class RecipeArgs:
    """Parsed common options (see ``--help`` of any recipe for their meaning)."""

    data: str = "synthetic"
    root: Path | None = None
    train: tuple[str, ...] = ()
    test: tuple[str, ...] = ()
    split: str | None = None
    allow_missing: bool = False
    gt_dir: Path | None = None
    camera: int = 2
    fov_deg: float | None = None
    stride: int | None = None
    preset: str = "tiny"
    out: Path = Path("runs")
    accelerator: str = "cpu"
    devices: int | str = 1
    strategy: str = "auto"
    seed: int = 0
    resume: bool = False
    quiet: bool = False
    depth: bool = False
    checkpoint: Path | None = None
    init: Path | None = None
    pose_init: Path | None = None

    @property
    def device(self) -> torch.device:
        """Where this process runs inference (evaluation, feature cache): its GPU or the CPU."""
        from recipes.experiment.distributed import process_device

        return process_device(self.accelerator)


def _positive(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(text)


def _sequences(text: str) -> tuple[str, ...]:
    """``"00-08"``, ``"09,10"`` or ``"0 3 5"``: KITTI-style ranges expand, keeping zero padding."""
    names: list[str] = []
    for part in text.replace(",", " ").split():
        if "-" in part and all(p.isdigit() for p in part.split("-", 1)):
            first, last = part.split("-", 1)
            width = len(first)
            names.extend(f"{i:0{width}d}" for i in range(int(first), int(last) + 1))
        else:
            names.append(part)
    return tuple(names)


def recipe_parser(description: str) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with the recipes' common options; add recipe-specific ones to it."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    data = parser.add_argument_group("data")
    data.add_argument("--data", choices=DATA_KINDS, default="synthetic", help="kind of frame source")
    data.add_argument(
        "--root", type=Path, help="dataset root (KITTI odometry/raw root, TUM folder of sequences, or a video file)"
    )
    data.add_argument(
        "--train",
        type=_sequences,
        default=(),
        help="training sequences, e.g. '00-08' (KITTI default: the paper's split)",
    )
    data.add_argument("--test", type=_sequences, default=(), help="test sequences, e.g. '09,10'")
    data.add_argument("--split", help="a named split of ltmvo.evaluation.splits (overrides --train/--test)")
    data.add_argument(
        "--allow-missing",
        action="store_true",
        help="evaluate the sequences of --split that exist; say what was skipped",
    )
    data.add_argument(
        "--gt-dir", type=Path, help="folder of KITTI-format ground truth files (e.g. pseudo ground truth for 11-21)"
    )
    data.add_argument("--camera", type=int, default=2, help="KITTI camera index (0/1 grey, 2/3 colour)")
    data.add_argument("--fov-deg", type=float, help="horizontal field of view of a video (its intrinsics)")
    data.add_argument(
        "--stride",
        type=_positive,
        help="use every N-th frame for training and testing (default: the preset's, 3 at tiny, 1 at paper)",
    )
    run = parser.add_argument_group("run")
    run.add_argument("--preset", choices=("paper", "tiny", "smoke"), default="tiny", help="model and input size")
    run.add_argument("--out", type=Path, help="output folder (default: runs/<recipe>-<preset>)")
    run.add_argument("--accelerator", default="cpu", help="Lightning accelerator: cpu, gpu, auto")
    run.add_argument("--devices", default="1", help="Lightning devices: a count or 'auto'")
    run.add_argument("--strategy", default="auto", help="Lightning strategy, e.g. ddp")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--resume", action="store_true", help="continue an interrupted run from its last.ckpt")
    run.add_argument(
        "--init",
        type=Path,
        help="start stage 1 from this ltmvo checkpoint's weights (fine-tuning, "
        "test-time training); its model configuration must be the preset's",
    )
    run.add_argument(
        "--pose-init",
        type=Path,
        help="start the pose encoder PEnc from this FlowNet-S checkpoint "
        "(FlowNetPytorch's FlyingChairs weights or recipes/pretrain_pose_encoder.py's, of the "
        "preset's width); recorded as model.pose_init; --init takes precedence",
    )
    run.add_argument("--quiet", action="store_true", help="no progress bars")
    run.add_argument("--depth", action="store_true", help="also evaluate single-view depth where ground truth exists")
    return parser


def parse_recipe_args(
    parser: argparse.ArgumentParser, recipe: str, argv: Sequence[str] | None = None
) -> tuple[RecipeArgs, argparse.Namespace]:
    """Parse ``argv``; returns the common options and the full namespace (for recipe-specific ones).

    A wrong ``--root`` is reported here, before any work starts.
    """
    ns = parser.parse_args(argv)
    if ns.root is not None and not ns.root.exists():
        parser.error(f"--root: {ns.root} does not exist")
    if ns.init is not None and not ns.init.is_file():
        parser.error(f"--init: {ns.init} is not a file")
    if ns.pose_init is not None and not ns.pose_init.is_file():
        parser.error(f"--pose-init: {ns.pose_init} is not a file")
    if ns.data != "synthetic" and ns.root is None:
        parser.error(f"--data {ns.data} needs --root (the dataset's location)")
    devices: int | str = int(ns.devices) if str(ns.devices).isdigit() else ns.devices
    args = RecipeArgs(
        data=ns.data,
        root=ns.root,
        train=tuple(ns.train),
        test=tuple(ns.test),
        split=ns.split,
        allow_missing=ns.allow_missing,
        gt_dir=ns.gt_dir,
        camera=ns.camera,
        fov_deg=ns.fov_deg,
        stride=ns.stride,
        preset=ns.preset,
        out=ns.out or Path("runs") / f"{recipe}-{ns.preset}",
        accelerator=ns.accelerator,
        devices=devices,
        strategy=ns.strategy,
        seed=ns.seed,
        resume=ns.resume,
        quiet=ns.quiet,
        depth=ns.depth,
        checkpoint=getattr(ns, "checkpoint", None),
        init=ns.init,
        pose_init=ns.pose_init,
    )
    return args, ns
