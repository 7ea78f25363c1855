"""The road plane's step lengths on a KITTI clip with the ground truth's motion: how far the
level-road model of predict's ``--camera-height`` is from the true step lengths.

An experiment script behind RESULTS.md:

    PYTHONPATH=. python tools/road_steps.py [--sequence 00] [--frames N] [--camera-height 1.65] [--depth-normal]

For every frame pair it searches the step length on the road
(``ltmvo.geometry.road_plane.road_step``) with the truth's rotation and translation direction, in
the frames predict's ``--camera-height`` searches (``recipes.experiment.metric_scale.RoadStream``:
the clip's own frames halved to at most 256 rows, K scaled with them), and prints the found over
the true length (median, quartiles, the largest error), the frames where none was found, and the
search's time per frame pair. The road is level (normal +y) unless ``--depth-normal``: then its
normal is the median over the clip of the RANSAC road planes in the shipped model's depth (or
``--checkpoint``'s), as predict takes it (there, over the frames so far). What is left is the road
model's error alone: a road that is not a plane of that normal at the given height.
"""

import argparse
import math
import time

import numpy as np
import torch

from envs.sources import KittiOdometry, Resized
from ltmvo.checkpoints import load_model
from ltmvo.evaluation.trajectory import relative_poses
from ltmvo.geometry.road_plane import RoadSearch, road_step
from ltmvo.road_scale import grey
from ltmvo.shipped import shipped_checkpoint
from recipes.experiment.metric_scale import MAX_STEP_PER_FRAME_M, RoadStream, road_size
from recipes.experiment.predict import frame_disparity

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--root", default="../shared/data/kitti_odometry")
parser.add_argument("--sequence", default="00")
parser.add_argument("--camera", type=int, default=0)
parser.add_argument("--frames", type=int, default=None, help="the clip's first N frames (all when absent)")
parser.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI: 1.65)")
parser.add_argument("--depth-normal", action="store_true", help="the road's normal from the model's depth")
parser.add_argument("--checkpoint", default=None, help="the model of --depth-normal (the shipped one when absent)")
parser.add_argument("--threads", type=int, default=2)
args = parser.parse_args()
torch.set_num_threads(args.threads)

clip = KittiOdometry(args.root, args.sequence, camera=args.camera)
frames_of_road = Resized(clip, *road_size(clip.image_size))
count = len(clip) if args.frames is None else min(args.frames, len(clip))
steps = relative_poses(clip.poses[:count])
K = torch.as_tensor(frames_of_road.K, dtype=torch.float32)
frames = [grey(frames_of_road.image(i)) for i in range(count)]
normal, plane = None, "a level road"
if args.depth_normal:
    model, config = load_model(args.checkpoint or shipped_checkpoint())
    working = Resized(clip, config.data.height, config.data.width)
    stream = RoadStream(working, args.camera_height, (config.loss.min_depth, config.loss.max_depth))
    for i in range(count):
        stream.observe(frame_disparity(model.eval(), working.image(i), torch.device("cpu")))
    normal = torch.as_tensor(stream.road_normal, dtype=torch.float32)
    pitch = math.degrees(math.atan2(float(normal[2]), float(normal[1])))
    plane = f"the road normal from the model's depth ({pitch:.2f} deg pitch)"
search = RoadSearch(max_step_m=MAX_STEP_PER_FRAME_M)
ratios, start = [], time.perf_counter()
for t in range(1, count):
    R, translation = (torch.as_tensor(x, dtype=torch.float32) for x in (steps[t - 1, :3, :3], steps[t - 1, :3, 3]))
    found = road_step(frames[t - 1], frames[t], K, R, translation, args.camera_height, normal=normal, search=search)
    ratios.append(found.step_m / float(np.linalg.norm(steps[t - 1, :3, 3])))
seconds = (time.perf_counter() - start) / max(count - 1, 1)
ratios = np.array(ratios)
kept = ratios[np.isfinite(ratios)]
height, width = frames_of_road.image_size
print(f"KITTI {args.sequence}, camera {args.camera}, frames 0-{count - 1}, road frames {height}x{width}, "
      f"camera height {args.camera_height:g} m, {plane}, the truth's rotations and directions")  # fmt: skip
if kept.size:
    q1, median, q3 = np.percentile(kept, [25, 50, 75])
    print(f"found over true step length: median {median:.3f}, quartiles {q1:.3f} / {q3:.3f}, "
          f"largest error {np.abs(kept - 1).max():.3f}")  # fmt: skip
else:
    print(f"found over true step length: {math.nan}")
print(f"no step found: {ratios.size - kept.size} of {ratios.size} frame pairs")
print(f"search: {seconds:.3f} s a frame pair at {torch.get_num_threads()} threads")
