"""Pretrain the pose encoder PEnc: FlowNet-S on procedurally generated optical flow.

The paper starts PEnc from FlowNet-S trained on FlyingChairs. This recipe trains the same network
(FlowNetPytorch's layers, names and multi-scale EPE) on flying shapes generated in-process
(``ltmvo.pretraining.flying_shapes``), at the preset's image size and network width, and writes a
checkpoint in FlowNetPytorch's layout with the run's settings and its held-out EPE. Start a VO run
from it with ``--pose-init FILE`` (any recipe) or ``ModelConfig.pose_init``.

    python recipes/pretrain_pose_encoder.py [--preset tiny|paper|smoke] [--steps N] [--out FILE]

At the tiny preset the default steps take about 7.5 minutes on one CPU thread.
"""

import argparse
from pathlib import Path

import cv2
import torch

from ltmvo.config import size_preset
from ltmvo.pretraining.checkpoint import save_pretrained
from ltmvo.pretraining.train import DEFAULT_BATCH, DEFAULT_LR, DEFAULT_STEPS, pretrain_flownet, pretrained_metadata
from recipes.experiment.cli import run_main


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--preset", choices=("paper", "tiny", "smoke"), default="tiny", help="network width and image size"
    )
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="optimisation steps")
    parser.add_argument("--batch", type=int, default=DEFAULT_BATCH, help="pairs per step")
    parser.add_argument("--lr", type=float, default=DEFAULT_LR, help="Adam's initial learning rate")
    parser.add_argument("--seed", type=int, default=0, help="seeds the initialisation and the data")
    parser.add_argument("--out", type=Path, help="checkpoint to write (default: runs/pose_encoder-<preset>.pt)")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads of torch and OpenCV")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    for name in ("steps", "batch", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: expected a positive integer, got {getattr(args, name)}")
    out = args.out or Path("runs") / f"pose_encoder-{args.preset}.pt"
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)

    size = size_preset(args.preset)
    print(
        f"FlowNet-S of width {size.channel_scale} on {size.height}x{size.width} flying shapes, "
        f"{args.steps} steps of {args.batch} pairs"
    )
    result = pretrain_flownet(
        size.channel_scale,
        size.height,
        size.width,
        steps=args.steps,
        seed=args.seed,
        lr=args.lr,
        batch=args.batch,
        progress=not args.quiet,
    )

    metadata = pretrained_metadata(args.preset, result, steps=args.steps, seed=args.seed, lr=args.lr, batch=args.batch)
    save_pretrained(out, result.model, metadata)
    ratio = result.held_out_epe / result.zero_flow_epe
    print(
        f"held-out EPE {result.held_out_epe:.3f} px vs zero flow {result.zero_flow_epe:.3f} px ({ratio:.2f}x); "
        f"training took {result.seconds:.0f} s"
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    run_main(main)
