"""Per-axis fit of the relative rotations and translations of an estimate against the ground truth.

An experiment script behind RESULTS.md:

    python tools/rotation_bias.py GT.txt EST.txt
    PYTHONPATH=. python tools/rotation_bias.py --checkpoint CKPT [--frames N]

The first form reads KITTI-format trajectory files, as a recipe writes them; the second streams a
checkpoint (ltmvo ``.pt`` or Lightning ``.ckpt``) over the first N frames of synthetic test
sequence 09 (every ``stride``-th frame, as the recipes take it; N = 300, the streaming
validation's) and prints its scores first. Prints, per axis, the correlation of the per-frame
rotation-vector components and their least-squares gain, and the mean of each.
"""

import argparse

import numpy as np
from scipy.spatial.transform import Rotation


def relative(poses: np.ndarray) -> list[np.ndarray]:
    return [np.linalg.inv(poses[i + 1]) @ poses[i] for i in range(len(poses) - 1)]


def report(gt: np.ndarray, est: np.ndarray) -> None:
    rg, re = relative(gt), relative(est)
    vg = np.array([Rotation.from_matrix(x[:3, :3]).as_rotvec() for x in rg])
    ve = np.array([Rotation.from_matrix(x[:3, :3]).as_rotvec() for x in re])
    for k, n in enumerate("xyz"):
        corr, gain = np.corrcoef(vg[:, k], ve[:, k])[0, 1], np.polyfit(vg[:, k], ve[:, k], 1)[0]
        print(
            f"rot {n}: corr {corr:.3f} gain {gain:.3f} mean gt {vg[:, k].mean():.5f} est {ve[:, k].mean():.5f} rad"
            f" ({np.degrees(vg[:, k].mean()):.3f} / {np.degrees(ve[:, k].mean()):.3f} deg)"
        )
    tg = np.array([x[:3, 3] for x in rg])
    te = np.array([x[:3, 3] for x in re])
    for k, n in enumerate("xyz"):
        corr = np.corrcoef(tg[:, k], te[:, k])[0, 1]
        print(f"trans {n}: corr {corr:.3f} mean gt {tg[:, k].mean():.4f} est {te[:, k].mean():.4f}")


def full(rows: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3] = rows.reshape(-1, 3, 4)
    return poses


parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("files", nargs="*", help="GT.txt EST.txt")
parser.add_argument("--checkpoint", default=None)
parser.add_argument("--frames", type=int, default=300)
args = parser.parse_args()
if args.checkpoint is None:
    report(full(np.loadtxt(args.files[0])), full(np.loadtxt(args.files[1])))
else:
    import torch

    from envs.evaluate import evaluate_agent
    from envs.sources import synthetic_split
    from envs.sources.base import Strided
    from ltmvo.agent import StreamingVO
    from ltmvo.checkpoints import load_model

    torch.set_num_threads(1)
    model, config = load_model(args.checkpoint)
    source = Strided(synthetic_split().test[0].source(config.data.height, config.data.width), config.data.stride)
    trajectory, gt, scores = evaluate_agent(StreamingVO.from_model_and_config(model, config), source[: args.frames])
    print({key: scores[key] for key in ("ate_m", "t_rel_percent", "r_rel_deg_per_m", "motion_correlation")})
    report(gt, trajectory)
