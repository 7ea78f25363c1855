"""A two-layer stage-1 start that takes its depth net and PEnc from a pair-baseline checkpoint.

An experiment script behind RESULTS.md:
``PYTHONPATH=. python docs/results/diagnosis/pair_baseline_start.py BASELINE.pt OUT.pt`` writes the
tiny two-layer net's usual start (everything seeded by ``optim.seed``) with the depth net (DEnc and
its decoder) and the pose encoder PEnc replaced by the baseline's; the recurrent layers and heads
start fresh. Train from it with ``python recipes/two_layer.py --init OUT.pt ...``.
"""

import argparse

from ltmvo.config import experiment_preset
from ltmvo.training.checkpoints import load_model, save_checkpoint
from recipes.experiment.pipeline import starting_model

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("baseline")
parser.add_argument("out")
args = parser.parse_args()
baseline, _ = load_model(args.baseline)
config = experiment_preset("two_layer", "tiny")
model = starting_model(config)
model.depth_net.load_state_dict(baseline.depth_net.state_dict())
model.pose_net.encoder.load_state_dict(baseline.pose_net.encoder.state_dict())
print(save_checkpoint(args.out, model, config, stage=1))
