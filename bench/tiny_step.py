"""Time one stage-1 training step at a size preset (default "tiny") on the CPU.

A step: the depth net on every frame of a batch of 7-frame snippets, the two-layer recurrent pose
net (with depth features and memory), L_full, backward, and an Adam step; then the same networks
and optimiser with a trivial loss, to show what the objective costs. The "tiny" preset is chosen so
that a full step takes under a second on a 2-core CPU.

    python bench/tiny_step.py [--preset tiny] [--batch 2] [--frames 7] [--steps 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import time

import torch

from ltmvo.config import LossConfig, ModelConfig, size_preset
from ltmvo.losses.objectives import full_objective
from ltmvo.nn.depth_net import build_depth_net
from ltmvo.nn.pose_net import build_pose_net


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--variant", default="two_layer", choices=["baseline", "one_layer", "two_layer"])
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--frames", type=int, default=7)
    parser.add_argument("--steps", type=int, default=5, help="timed steps (after 2 warm-up steps)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    size = size_preset(args.preset)
    cfg = ModelConfig(pose_net=args.variant, channel_scale=size.channel_scale, memory_capacity=args.frames)
    depth_net, pose_net = build_depth_net(cfg), build_pose_net(cfg)
    params = [*depth_net.parameters(), *pose_net.parameters()]
    optimizer = torch.optim.Adam(params, lr=5e-5)
    b, n, h, w = args.batch, args.frames, size.height, size.width
    frames = torch.rand(b, n, 3, h, w)
    K = torch.tensor([[0.58 * w, 0.0, 0.5 * w], [0.0, 1.92 * h, 0.5 * h], [0.0, 0.0, 1.0]]).expand(b, 3, 3)
    weights = LossConfig()

    def step(with_objective: bool) -> None:
        disps, feats = depth_net(frames.flatten(0, 1))
        disps = [d.view(b, n, *d.shape[1:]) for d in disps]
        depth_features = feats[-1].view(b, n, *feats[-1].shape[1:])
        poses = pose_net(frames, depth_features)
        if with_objective:
            loss = full_objective(frames, disps, poses, K, weights)["total"]
        else:  # the same networks and optimiser with a trivial loss: what the objective costs
            loss = sum(d.mean() for d in disps) + sum(v.square().sum() for k, v in poses.items() if k.endswith("_vec"))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def timed(with_objective: bool) -> list[float]:
        for _ in range(2):
            step(with_objective)
        times = []
        for _ in range(args.steps):
            start = time.perf_counter()
            step(with_objective)
            times.append(time.perf_counter() - start)
        return sorted(times)

    full, nets_only = timed(True), timed(False)
    n_params = sum(p.numel() for p in params)
    print(
        f"preset {args.preset} ({h}x{w}, width {size.channel_scale}), variant {args.variant}, "
        f"batch {b} x {n} frames, {n_params / 1e6:.2f} M parameters, {args.threads} threads:\n"
        f"  training step (L_full): median {full[len(full) // 2]:.3f} s, min {full[0]:.3f} s, max {full[-1]:.3f} s\n"
        f"  networks only (trivial loss): median {nets_only[len(nets_only) // 2]:.3f} s, min {nets_only[0]:.3f} s"
    )


if __name__ == "__main__":
    main()
