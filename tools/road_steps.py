"""The road plane's step lengths on a KITTI clip with the ground truth's motion: how far the
level-road model of predict's ``--camera-height`` is from the true step lengths.

An experiment script behind RESULTS.md:

    PYTHONPATH=. python tools/road_steps.py [--sequence 00] [--frames N] [--camera-height 1.65]

For every frame pair it searches the step length on the road
(``ltmvo.geometry.road_plane.road_step``) with the truth's rotation and translation direction, in
the frames predict's ``--camera-height`` searches (``recipes.experiment.metric_scale.RoadStream``:
the clip's own frames halved to at most 256 rows, K scaled with them), and prints the found over
the true length (median, quartiles, the largest error), the frames where none was found, and the
search's time per frame pair. What is left is the model's error alone: a road that is not level
under the camera, or a camera that is not at the given height.
"""

import argparse
import math
import time

import numpy as np
import torch

from envs.sources import KittiOdometry
from ltmvo.evaluation.trajectory import relative_poses
from ltmvo.geometry.road_plane import road_step
from ltmvo.road_scale import grey
from recipes.experiment.metric_scale import RoadStream

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--root", default="../shared/data/kitti_odometry")
parser.add_argument("--sequence", default="00")
parser.add_argument("--camera", type=int, default=0)
parser.add_argument("--frames", type=int, default=None, help="the clip's first N frames (all when absent)")
parser.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI: 1.65)")
parser.add_argument("--threads", type=int, default=2)
args = parser.parse_args()
torch.set_num_threads(args.threads)

clip = KittiOdometry(args.root, args.sequence, camera=args.camera)
road = RoadStream(clip, args.camera_height)
count = len(clip) if args.frames is None else min(args.frames, len(clip))
steps = relative_poses(clip.poses[:count])
K = torch.as_tensor(road.source.K, dtype=torch.float32)
frames = [grey(road.source.image(i)) for i in range(count)]
ratios, start = [], time.perf_counter()
for t in range(1, count):
    R, translation = (torch.as_tensor(x, dtype=torch.float32) for x in (steps[t - 1, :3, :3], steps[t - 1, :3, 3]))
    found = road_step(frames[t - 1], frames[t], K, R, translation, args.camera_height, search=road.scale.search)
    ratios.append(found.step_m / float(np.linalg.norm(steps[t - 1, :3, 3])))
seconds = (time.perf_counter() - start) / max(count - 1, 1)
ratios = np.array(ratios)
kept = ratios[np.isfinite(ratios)]
height, width = road.source.image_size
print(f"KITTI {args.sequence}, camera {args.camera}, frames 0-{count - 1}, road frames {height}x{width}, "
      f"camera height {args.camera_height:g} m, the truth's rotations and directions")  # fmt: skip
if kept.size:
    q1, median, q3 = np.percentile(kept, [25, 50, 75])
    print(f"found over true step length: median {median:.3f}, quartiles {q1:.3f} / {q3:.3f}, "
          f"largest error {np.abs(kept - 1).max():.3f}")  # fmt: skip
else:
    print(f"found over true step length: {math.nan}")
print(f"no step found: {ratios.size - kept.size} of {ratios.size} frame pairs")
print(f"search: {seconds:.3f} s a frame pair at {torch.get_num_threads()} threads")
