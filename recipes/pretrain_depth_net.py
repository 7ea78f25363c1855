"""Pretrain the depth net (DEnc and its decoder) on the exact depth of generated primitive scenes.

The paper starts DEnc from an ImageNet-trained ResNet-18. This recipe trains the whole depth net of
a preset (its image size; the depth net's channel scale, ``--channel-scale``, defaults to the
default recipe's) on textured planes, boxes, spheres and poles ray cast in-process
(``ltmvo.pretraining.primitive_scenes``), with the scale-invariant log loss, and writes a
checkpoint with the run's settings and its held-out Abs Rel beside a constant depth's. Start a VO
run from it with ``--depth-init FILE`` (any recipe) or ``ModelConfig.depth_init``.

    python recipes/pretrain_depth_net.py [--preset tiny|paper|smoke] [--steps N] [--out FILE]
"""

import argparse
from pathlib import Path

import cv2
import torch

from ltmvo.config import experiment_preset, size_preset
from ltmvo.pretraining.depth_checkpoint import save_pretrained_depth
from ltmvo.pretraining.depth_train import (
    DEPTH_BANK,
    DEPTH_BATCH,
    DEPTH_LR,
    DEPTH_STEPS,
    TARGET_MEDIAN_DEPTH,
    depth_pretraining_metadata,
    pretrain_depth_net,
)
from recipes.experiment.cli import run_main


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=("paper", "tiny", "smoke"), default="tiny", help="image size")
    parser.add_argument(
        "--channel-scale", type=float, help="the depth net's channel multiplier (default: the preset's recipes')"
    )
    parser.add_argument("--steps", type=int, default=DEPTH_STEPS, help="optimisation steps")
    parser.add_argument("--batch", type=int, default=DEPTH_BATCH, help="images per step")
    parser.add_argument("--bank", type=int, default=DEPTH_BANK, help="rendered scenes the steps draw from")
    parser.add_argument("--lr", type=float, default=DEPTH_LR, help="Adam's initial learning rate")
    parser.add_argument("--seed", type=int, default=0, help="seeds the initialisation and the scenes")
    parser.add_argument(
        "--target-median-depth", type=float, default=TARGET_MEDIAN_DEPTH, help="each image's depth target's median"
    )
    parser.add_argument("--out", type=Path, help="checkpoint to write (default: runs/depth_net-<preset>.pt)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads of torch and OpenCV")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    for name in ("steps", "batch", "bank", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: expected a positive integer, got {getattr(args, name)}")
    if args.channel_scale is not None and not args.channel_scale > 0:
        parser.error(f"--channel-scale: expected a positive multiplier, got {args.channel_scale}")
    out = args.out or Path("runs") / f"depth_net-{args.preset}.pt"
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)

    size = size_preset(args.preset)
    scale = args.channel_scale or experiment_preset("two_stage", args.preset).model.depth_net_channel_scale
    options = {"steps": args.steps, "seed": args.seed, "lr": args.lr, "batch": args.batch, "bank": args.bank}
    options["target_median_depth"] = args.target_median_depth
    print(f"depth net of channel scale {scale:g} on {size.height}x{size.width} primitive scenes, {args.steps} steps")
    result = pretrain_depth_net(scale, size.height, size.width, **options, progress=not args.quiet)
    save_pretrained_depth(out, result.model, depth_pretraining_metadata(args.preset, scale, result, **options))
    print(
        f"held-out Abs Rel {result.held_out_abs_rel:.3f} vs a constant depth {result.constant_abs_rel:.3f} "
        f"(median scaling); rendering and training took {result.seconds:.0f} s"
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    run_main(main)
