"""The scale of each step on a real clip: the learned and refined poses' step lengths against the
truth's, and what test-time corrections of the per-frame scale do to them.

An experiment script behind RESULTS.md:

    PYTHONPATH=. python tools/step_scale.py [--checkpoint CKPT] [--sequence 06] [--frames N]

It streams a checkpoint over a KITTI odometry clip (every frame, at the model's working size, the
learned pose of ``ltmvo.agent.StreamingVO`` and the refined pose of ``ltmvo.pose_refinement``,
as predict's ``--pose learned`` and ``--pose refined`` do) and keeps each frame's depth D_t. The
rotations are kept and each step's translation is rescaled by:

- ``as estimated``: nothing (predict's output, before its one global scale);
- ``median of 9 step lengths``: each length replaced by the median of the 9 centred on it;
- ``running mean of step lengths``: a causal exponential mean (weight 0.3 on the new step);
- ``ground plane per frame``: 1 / h_t, h_t the camera's height above the road in D_t
  (``ltmvo.geometry.ground_plane.camera_height``, median of the 9 frames centred on t), as DNet
  scales each frame, in place of predict's one median over the clip;
- ``keyframe depth consistency``: the factor c_t that makes c_t D_t agree (median log ratio) with
  the last keyframe's depth moved into view t by the rescaled poses, a new keyframe every 10 frames,
  as a monocular VO carries its map's scale from frame to frame;
- ``true step lengths`` and ``constant step length``: references that read the truth (each length
  the true one) or assume a constant speed (each length the median).

Every trajectory is scored after Sim(3) alignment (``ltmvo.evaluation.score_trajectory``), with
"step-length error" the spread (std / mean) of estimated over true step lengths. Below the table:
the refined pose's estimated over true step length, step by step, and the keyframe factors c_t.
"""

import argparse
import math

import numpy as np
import torch
from scipy.ndimage import median_filter

from envs.sources import KittiOdometry
from envs.sources.base import Resized
from ltmvo.agent import StreamingVO
from ltmvo.checkpoints import load_model
from ltmvo.evaluation import score_trajectory
from ltmvo.evaluation.trajectory import chain, relative_poses
from ltmvo.geometry.camera import backproject, project, sample
from ltmvo.geometry.ground_plane import camera_height
from ltmvo.nn.depth_net import disp_to_depth
from ltmvo.pose_refinement import refine_pose
from ltmvo.shipped import shipped_checkpoint
from recipes.experiment.predict import frame_disparity

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--checkpoint", default=None, help="ltmvo .pt or Lightning .ckpt (the shipped model when absent)")
parser.add_argument("--root", default="../shared/data/kitti_odometry")
parser.add_argument("--sequence", default="06")
parser.add_argument("--camera", type=int, default=0)
parser.add_argument("--frames", type=int, default=None, help="the clip's first N frames (all when absent)")
parser.add_argument("--threads", type=int, default=2)
args = parser.parse_args()
torch.set_num_threads(args.threads)

model, config = load_model(args.checkpoint or shipped_checkpoint())
source = Resized(KittiOdometry(args.root, args.sequence, camera=args.camera), config.data.height, config.data.width)
count = len(source) if args.frames is None else min(args.frames, len(source))
K = torch.as_tensor(source.K, dtype=torch.float32)
gt = source.poses[:count]
frames = [source.image(i) for i in range(count)]
images = [torch.from_numpy(frame).permute(2, 0, 1).float() / 255.0 for frame in frames]
learned = StreamingVO.from_model_and_config(model, config).run(images)
# D_t [H, W] of each frame, as RefinedVO takes it
depth_range = (config.loss.min_depth, config.loss.max_depth)
depths = [disp_to_depth(frame_disparity(model, frame, torch.device("cpu")), *depth_range)[1][0, 0] for frame in frames]
refined = np.stack(
    [
        refine_pose(torch.from_numpy(learned[t - 1]).float(), images[t - 1], images[t], depths[t], K)[0].double()
        for t in range(1, count)
    ]
)
true_lengths = np.linalg.norm(relative_poses(gt)[:, :3, 3], axis=1)
window = min(9, 2 * ((count - 1) // 2) - 1)
# keyframe depth consistency: a new keyframe every KEYFRAME_EVERY frames, each step's log factor
# searched within SEARCH of its keyframe's
KEYFRAME_EVERY, SEARCH = 10, 0.4


def step_lengths(steps: np.ndarray) -> np.ndarray:
    return np.linalg.norm(steps[..., :3, 3], axis=-1)


def scaled(steps: np.ndarray, factors: np.ndarray | float) -> np.ndarray:
    """``steps`` ``[..., 4, 4]`` with each translation multiplied by its factor."""
    out = steps.copy()
    out[..., :3, 3] *= np.asarray(factors)[..., None]
    return out


def with_lengths(steps: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``steps`` ``[N-1, 4, 4]`` with each translation rescaled to ``lengths`` ``[N-1]``."""
    return scaled(steps, lengths / step_lengths(steps).clip(min=1e-12))


def running_mean(lengths: np.ndarray, weight: float = 0.3) -> np.ndarray:
    out = lengths.copy()
    for t in range(1, len(out)):
        out[t] = (1.0 - weight) * out[t - 1] + weight * lengths[t]
    return out


def ground_per_frame(steps: np.ndarray) -> np.ndarray:
    heights = np.array([camera_height(depths[t].double(), K.double()) for t in range(1, count)])
    heights = np.where(np.isfinite(heights), heights, np.nanmedian(heights))
    return scaled(steps, 1.0 / median_filter(heights, window, mode="nearest"))


def log_depth_mismatch(key: int, key_scale: float, t: int, T_key_to_t: np.ndarray, scale: float) -> float:
    """Median over the keyframe's pixels seen in view t of log(scale D_t(p') / z'), z' their depth there."""
    height, width = depths[key].shape
    points = backproject((key_scale * depths[key].double())[None, None], K.double()[None]).reshape(3, -1)
    T = torch.from_numpy(T_key_to_t)
    moved = (T[:3, :3] @ points + T[:3, 3:]).reshape(1, 3, height, width)
    pixels, z = project(moved, K.double()[None])
    u, v = pixels[..., 0], pixels[..., 1]
    seen = (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1) & (z[:, 0] > 1e-3)
    there = sample((scale * depths[t].double())[None, None], pixels)[:, 0]
    ratios = torch.log(there / z[:, 0].clamp(min=1e-6))[seen]
    return float(ratios.median()) if ratios.numel() else 0.0


def keyframe_of(t: int) -> int:
    """The keyframe whose depth frame t's factor is matched to."""
    return KEYFRAME_EVERY * ((t - 1) // KEYFRAME_EVERY)


def keyframe_consistency(steps: np.ndarray) -> np.ndarray:
    factors, poses = [1.0], [np.eye(4)]  # c_t; T_{0->t}
    for t in range(1, count):
        key = keyframe_of(t)
        T_key_to_previous = poses[t - 1] @ np.linalg.inv(poses[key])
        low, high = math.log(factors[key]) - SEARCH, math.log(factors[key]) + SEARCH  # the mismatch grows with it
        for _ in range(30):
            middle = 0.5 * (low + high)
            step = scaled(steps[t - 1], math.exp(middle))
            if log_depth_mismatch(key, factors[key], t, step @ T_key_to_previous, math.exp(middle)) > 0:
                high = middle
            else:
                low = middle
        factors.append(math.exp(0.5 * (low + high)))
        poses.append(scaled(steps[t - 1], factors[t]) @ poses[t - 1])
    return scaled(steps, np.array(factors[1:]))


corrections = {
    "as estimated": lambda s: s,
    f"median of {window} step lengths": lambda s: with_lengths(
        s, median_filter(step_lengths(s), window, mode="nearest")
    ),
    "running mean of step lengths": lambda s: with_lengths(s, running_mean(step_lengths(s))),
    "ground plane per frame": ground_per_frame,
    "keyframe depth consistency": keyframe_consistency,
    "true step lengths (reads the truth)": lambda s: with_lengths(s, true_lengths),
    "constant step length": lambda s: with_lengths(s, np.full(len(s), np.median(step_lengths(s)))),
}
keyframe_factors = {}
size = f"{config.data.height}x{config.data.width}"
print(f"KITTI {args.sequence}, camera {args.camera}, frames 0-{count - 1}, every frame, {size}")
print("| pose | step scale | ATE (m) | Rel. trans. (%) | Rel. rot. (deg/m) | corr. rot / trans | step-length error |")
print("|:---|:---|---:|---:|---:|---:|---:|")
for pose, steps in (("learned", learned), ("refined", refined)):
    for name, correct in corrections.items():
        corrected = correct(steps)
        scores = score_trajectory(gt, chain(corrected))
        ratio = step_lengths(corrected) / true_lengths
        correlation = scores["motion_correlation"]
        print(
            f"| {pose} | {name} | {scores['ate_m']:.3f} | {scores['t_rel_percent']:.2f} "
            f"| {scores['r_rel_deg_per_m']:.3f} | {correlation['rotation']:.2f} / {correlation['translation']:.2f} "
            f"| {ratio.std() / ratio.mean():.3f} |"
        )
        if correct is keyframe_consistency:  # c_t, derived from the corrected steps
            keyframe_factors[pose] = np.concatenate([[1.0], step_lengths(corrected) / step_lengths(steps)])
ratio = step_lengths(refined) / true_lengths
print("refined step length over the true one, step by step, over its mean:", *np.round(ratio / ratio.mean(), 3))
for pose, scales in keyframe_factors.items():
    from_key = np.abs(np.log(scales[1:] / scales[[keyframe_of(t) for t in range(1, count)]]))
    bounded = int((from_key > SEARCH - 1e-3).sum())
    quartiles = np.percentile(scales, [25, 50, 75])
    print(
        f"keyframe depth consistency, {pose} pose: the factor c_t at the last frame {scales[-1]:.3f} (the first: 1), "
        f"quartiles over the frames {quartiles[0]:.3f} / {quartiles[1]:.3f} / {quartiles[2]:.3f}, "
        f"{bounded} frames at the search's bound (a factor e^0.4 from the keyframe's)"
    )
