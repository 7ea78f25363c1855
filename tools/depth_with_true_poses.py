"""The depth net alone, trained with L_A and the true poses: how far it gets at the tiny preset.

An experiment script behind RESULTS.md. The tiny preset's depth net, its snippets (every third
frame, 7 frames, batch 2, augmentation), its loss settings (L_A with auto-masking from step 300,
L_S) and its stage-1 learning rate, for the stage-1 budget of steps; the poses of the warps are
the ground truth's (their translations scaled by ``--trans-scale``, a global scale that median
scaling removes), so only the depth can be wrong. Every ``--eval-every`` steps it prints the depth
metrics on the test sequences' frames (every 10th frame of test sequences 09 and 10, median
scaling, the exact depth), beside one constant depth per image: rendered at the working size, or
with ``--recipe-frames`` as the recipes score them (``recipes.experiment.report``: rendered at
192 x 640 and resized to the working size, against the exact depth at 192 x 640).

    PYTHONPATH=. python tools/depth_with_true_poses.py [--trans-scale 0.05] [--learn-scale] \
        [--width W] [--lr LR] [--depth-init FILE|procedural] [--recipe-frames] [--train-native]
"""

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch

from envs.snippets import SnippetDataset
from envs.sources import synthetic_split
from envs.sources.base import Resized, Strided
from envs.sources.cached import FrameCache
from ltmvo.config import experiment_preset
from ltmvo.evaluation.depth import evaluate_depth, resize_depth
from ltmvo.losses.objectives import full_objective
from ltmvo.nn.depth_net import disp_to_depth
from ltmvo.nn.vo_model import VOModel
from ltmvo.pretraining import load_depth_init, resolve_depth_init
from recipes.experiment.data import SYNTHETIC_NATIVE

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--steps", type=int, default=1500)
parser.add_argument("--eval-every", type=int, default=300)
parser.add_argument("--threads", type=int, default=2)
parser.add_argument("--seed", type=int, default=0)
# the true translations in metres, against a depth net that starts near 0.2 m (sigmoid 0.5): scaled
# down so that the warps start within the image; median scaling removes the global scale
parser.add_argument("--trans-scale", type=float, default=0.05)
# the translations' scale as one learned parameter (from --trans-scale), as a pose net's would follow
# the depth net's scale in joint training; the true rotations and translation directions stay fixed
parser.add_argument("--learn-scale", action="store_true")
# the networks' channel multiplier (the tiny preset's ModelConfig.channel_scale when absent)
parser.add_argument("--width", type=float, default=None)
# the depth net's learning rate (the tiny preset's stage-1 rate when absent)
parser.add_argument("--lr", type=float, default=None)
# where the depth net starts (ModelConfig.depth_init: a file, or "procedural"); its scores at step 0 are printed
parser.add_argument("--depth-init", default=None)
# score the test frames as the recipes do (rendered at the native size, resized), not as rendered at the working size
parser.add_argument("--recipe-frames", action="store_true")
# train on frames rendered at the native size and resized to the working size, as the test frames are
parser.add_argument("--train-native", action="store_true")
args = parser.parse_args()
torch.set_num_threads(args.threads)
torch.manual_seed(args.seed)

config = experiment_preset("baseline", "tiny")
data, loss = config.data, replace(config.loss, use_abs_appearance=False, use_cycle=False)
split = synthetic_split()
if args.train_native:
    # kept once resized (FrameCache), as the recipes keep their training frames: a native render is slow
    train = [
        FrameCache(Resized(Strided(s.source(*SYNTHETIC_NATIVE), data.stride), data.height, data.width))
        for s in split.train
    ]
else:
    train = [Strided(s.source(data.height, data.width), data.stride) for s in split.train]
dataset = SnippetDataset(train, data.snippet_length, height=data.height, width=data.width, augment=True)
if args.recipe_frames:  # the images resized from the native renders, the depth the native one
    tests = [
        (Resized(native, data.height, data.width), native)
        for native in (s.source(*SYNTHETIC_NATIVE) for s in split.test)
    ]
else:
    tests = [(source, source) for source in (s.source(data.height, data.width) for s in split.test)]
model = VOModel.from_config(replace(config.model, channel_scale=args.width or config.model.channel_scale))
if args.depth_init is not None:
    start_file = resolve_depth_init(replace(config.model, depth_init=args.depth_init), data.height, data.width)
    load_depth_init(model, start_file)
log_scale = torch.tensor(float(np.log(args.trans_scale)), requires_grad=args.learn_scale)
params = [*model.depth_net.parameters(), *([log_scale] if args.learn_scale else [])]
optimizer = torch.optim.Adam(params, args.lr or config.optim.lr)


def depth_metrics() -> dict[str, dict[str, float]]:
    model.eval()
    out = {}
    with torch.inference_mode():
        for source, exact in tests:
            gts, preds, blind = [], [], []
            for index in range(0, len(source) // data.stride, 10):
                frame = index * data.stride
                image = torch.from_numpy(source.image(frame)).permute(2, 0, 1).float().div(255.0)[None, None]
                disps, _ = model.depth(image)
                _, depth = disp_to_depth(disps[0][0, 0, 0], loss.min_depth, loss.max_depth)
                gt = exact.depth(frame)
                gts.append(gt)
                preds.append(resize_depth(depth.numpy(), gt.shape))
                blind.append(np.ones_like(gt))
            learned, constant = evaluate_depth(gts, preds).mean, evaluate_depth(gts, blind).mean
            out[exact.name] = {
                "abs_rel": round(learned.abs_rel, 3),
                "a1": round(learned.a1, 3),
                "blind_abs_rel": round(constant.abs_rel, 3),
                "blind_a1": round(constant.a1, 3),
            }
    model.train()
    return out


rng = np.random.default_rng(args.seed)
if args.depth_init is not None:
    print(json.dumps({"step": 0, **depth_metrics()}), flush=True)
start = time.time()
for step in range(1, args.steps + 1):
    items = [dataset[int(i)] for i in rng.integers(0, len(dataset), data.batch_size)]
    frames = torch.stack([item["frames"] for item in items]).contiguous()
    inputs = torch.stack([item["frames_aug"] for item in items]).contiguous()
    K = torch.stack([item["K"] for item in items]).float()
    world = torch.stack([item["poses"] for item in items]).double()  # P_t: camera t to camera 0
    rel = (torch.linalg.inv(world[:, 1:]) @ world[:, :-1]).float()  # T_{t-1->t}
    top = torch.cat([rel[..., :3, :3], rel[..., :3, 3:] * log_scale.exp()], dim=-1)
    rel = torch.cat([top, rel[..., 3:, :]], dim=-2)
    disps, _ = model.depth(inputs)
    terms = full_objective(frames, disps, {"rel": rel}, K, loss)
    optimizer.zero_grad()
    terms["total"].backward()
    optimizer.step()
    if step % args.eval_every == 0:
        report = {"step": step, "loss": round(float(terms["total"].detach()), 5), "s": round(time.time() - start)}
        report["trans_scale"] = round(float(log_scale.detach().exp()), 4)
        print(json.dumps({**report, **depth_metrics()}), flush=True)
