"""A stage-1 start whose disparity sigmoid begins far from the near end of its range.

An experiment script behind RESULTS.md:
``PYTHONPATH=. python docs/results/diagnosis/far_disparity_start.py OUT.pt [--sigmoid 0.01]`` writes the
tiny two-layer net's usual start (PEnc from the procedural pretraining, everything else seeded by
``optim.seed``) with the bias of every disparity head set to logit(sigmoid), so that a flat input
starts at that sigmoid (0.5 with the default zero bias: a depth of twice ``min_depth``; 0.01: about
9 at ``min_depth`` 0.1). Train from it with ``python recipes/two_layer.py --init OUT.pt ...``.
"""

import argparse
import math

import torch

from ltmvo.config import experiment_preset
from ltmvo.training.checkpoints import save_checkpoint
from recipes.experiment.pipeline import starting_model

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("out")
parser.add_argument("--sigmoid", type=float, default=0.01)
args = parser.parse_args()
config = experiment_preset("two_layer", "tiny")
model = starting_model(config)
with torch.no_grad():
    for head in model.depth_net.decoder.dispconv.values():
        head.conv.bias.fill_(math.log(args.sigmoid / (1.0 - args.sigmoid)))
print(save_checkpoint(args.out, model, config, stage=1))
