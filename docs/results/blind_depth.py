"""Blind depth: one constant depth per image, median-scaled, scored like the recipes' depth metrics.

The reference a learned depth must beat: with per-image median scaling, a constant prediction
becomes the median of the ground truth. Same test frames (every 10th of the recipe's test
sequences), the same full-resolution ground truth, 1e-3..80 m, as ``recipes.experiment.report``.

    PYTHONPATH=. python docs/results/blind_depth.py [--preset tiny]
"""

import argparse
import json

import numpy as np

from envs.sources.base import Resized
from ltmvo.config import experiment_preset
from ltmvo.evaluation.depth import evaluate_depth
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.data import build_data

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--preset", default="tiny")
preset = parser.parse_args().preset
args, _ = parse_recipe_args(recipe_parser(""), "blind_depth", ["--preset", preset])
data = build_data(args, experiment_preset("two_stage", preset).data)
out = {}
for source in data.test:
    native = source.source if isinstance(source, Resized) else source
    gts = [native.depth(i) for i in range(0, len(source), 10)]
    out[source.name] = evaluate_depth(gts, [np.ones_like(g) for g in gts]).mean.as_dict()
print(json.dumps(out, indent=1))
