"""Flow of a flying-shapes FlowNet-S on the synthetic street sequences (an experiment script, not library code).

The true flow from frame i to frame i + GAP comes from the source's exact depth and poses:
p' = proj(K T_{i->j} D_i(p) K^-1 p), T_{i->j} = P_j^-1 P_i with camera-to-world poses P. A pixel
counts where p' falls inside frame j, in front of the camera, and unoccluded (its depth in camera j
within 3 % of frame j's depth there). The script prints the mean end-point error (px) over those
pixels of the pretrained FlowNet-S, of the same network untrained, and of a zero flow.

Run from the repository root, e.g.

    OMP_NUM_THREADS=1 PYTHONPATH=. python tools/flow_on_synthetic_streets.py \\
        --checkpoint /tmp/pretrain/tiny.pt --sequence 9 --pairs 50 --gap 3
"""

import argparse
import json

import numpy as np
import torch
import torch.nn.functional as F

from envs.sources import SyntheticSource, synthetic_split
from ltmvo.geometry.camera import backproject, project
from ltmvo.geometry.se3 import relative
from ltmvo.nn.flownet_decoder import FlowNetS, load_flownets_weights
from ltmvo.pretraining import checkpoint_metadata

OCCLUSION_TOLERANCE = 0.03


def true_flow(source: SyntheticSource, i: int, j: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``[1, 2, H, W]`` flow from frame i to frame j and ``[1, 1, H, W]`` bool validity."""
    K = torch.from_numpy(source.K).double()[None]
    depth_i = torch.from_numpy(source.depth(i)).double()[None, None]
    depth_j = torch.from_numpy(source.depth(j)).double()[None, None]
    poses = torch.from_numpy(source.poses[[i, j]])
    T = relative(poses[0], poses[1])  # camera i -> camera j
    points = backproject(depth_i, K)
    _, _, h, w = points.shape
    moved = (T[:3, :3] @ points.reshape(3, -1) + T[:3, 3:]).reshape(1, 3, h, w)
    pixels, z = project(moved, K)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    flow = torch.stack([pixels[..., 0] - u, pixels[..., 1] - v], dim=1)
    grid = torch.stack([pixels[..., 0] / (w - 1) * 2 - 1, pixels[..., 1] / (h - 1) * 2 - 1], dim=-1)
    seen_depth = F.grid_sample(depth_j, grid, mode="bilinear", align_corners=True)
    inside = (pixels[..., 0] >= 0) & (pixels[..., 0] <= w - 1) & (pixels[..., 1] >= 0) & (pixels[..., 1] <= h - 1)
    visible = (z > 0) & ((z - seen_depth).abs() <= OCCLUSION_TOLERANCE * z)
    return flow.float(), (inside[:, None] & visible)


def image(source: SyntheticSource, i: int) -> torch.Tensor:
    return torch.from_numpy(source.image(i)).permute(2, 0, 1).float().div(255.0)[None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="recipes/pretrain_pose_encoder.py's output")
    parser.add_argument("--sequence", type=int, default=9, help="synthetic sequence seed (9 and 10 are the test split)")
    parser.add_argument("--pairs", type=int, default=50)
    parser.add_argument("--gap", type=int, default=3, help="frames between a pair's two (the tiny preset's stride)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    metadata = checkpoint_metadata(args.checkpoint)
    height, width = metadata.get("image_size", (64, 128))
    pretrained = FlowNetS.of_width(metadata["width"])
    load_flownets_weights(pretrained, args.checkpoint)
    torch.manual_seed(0)
    untrained = FlowNetS.of_width(metadata["width"])
    sequence = next(s for s in synthetic_split().test + synthetic_split().train if s.seed == args.sequence)
    source = sequence.source(height, width)
    starts = np.linspace(0, len(source) - 1 - args.gap, args.pairs).round().astype(int)

    sums = {"pretrained": 0.0, "untrained": 0.0, "zero flow": 0.0}
    magnitude, pixels = 0.0, 0
    with torch.no_grad():
        for i in starts:
            flow, valid = true_flow(source, int(i), int(i) + args.gap)
            a, b = image(source, int(i)), image(source, int(i) + args.gap)
            mask = valid[:, 0]
            estimates = {
                "pretrained": pretrained.eval().flow(a, b),
                "untrained": untrained.eval().flow(a, b),
                "zero flow": torch.zeros_like(flow),
            }
            for name, estimate in estimates.items():
                sums[name] += float(torch.linalg.vector_norm(estimate - flow, dim=1)[mask].sum())
            magnitude += float(torch.linalg.vector_norm(flow, dim=1)[mask].sum())
            pixels += int(mask.sum())
    result = {name: total / pixels for name, total in sums.items()}
    result.update(
        pixels_scored=pixels,
        valid_fraction=pixels / (len(starts) * height * width),
        mean_true_flow_px=magnitude / pixels,
        pairs=len(starts),
        gap=args.gap,
        sequence=args.sequence,
        size=[height, width],
        checkpoint=str(args.checkpoint),
    )
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
