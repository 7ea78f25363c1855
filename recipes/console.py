"""The console commands that ``pip install`` puts on the PATH (``[project.scripts]`` in pyproject):

- ``ltmvo-train RECIPE [OPTIONS]``: a training recipe, ``python recipes/RECIPE.py [OPTIONS]``
  (RECIPE: one of :data:`TRAIN_RECIPES`);
- ``ltmvo-predict [OPTIONS]``: ``python recipes/predict.py [OPTIONS]``;
- ``ltmvo-eval``: ``python -m ltmvo.evaluation`` (:func:`ltmvo.evaluation.__main__.main`);
- ``ltmvo-export``: ``python -m ltmvo.export`` (:func:`ltmvo.export.cli.main`).

Each takes the options of the form it stands for, and ends as it does: one line and exit status 2
for a bad option or an error that escapes the recipe. ``sys.argv`` is left as the command gave it,
so that Lightning's DDP launcher, which starts the same command once per extra device, starts
``ltmvo-train RECIPE ...`` again.
"""

from __future__ import annotations

import importlib
import sys

from recipes.experiment.cli import run_main, usage_error

__all__ = ["TRAIN_RECIPES", "predict", "train"]

#: the recipes ``ltmvo-train`` runs (``recipes/<name>.py``)
TRAIN_RECIPES = (
    "baseline",
    "one_layer",
    "two_layer",
    "two_stage",
    "ablations",
    "pretrain_pose_encoder",
    "pretrain_depth_net",
)


def train() -> None:
    """``ltmvo-train RECIPE [OPTIONS]``: the recipe's ``main`` on the options."""
    argv = sys.argv[1:]
    if argv and argv[0] in ("-h", "--help"):
        print(f"usage: ltmvo-train RECIPE [OPTIONS]  (RECIPE: {', '.join(TRAIN_RECIPES)}; ltmvo-train RECIPE --help)")
        return
    if not argv or argv[0] not in TRAIN_RECIPES:
        got = repr(argv[0]) if argv else "nothing"
        usage_error(f"RECIPE: expected one of {', '.join(TRAIN_RECIPES)}; got {got}")
    recipe = importlib.import_module(f"recipes.{argv[0]}")
    run_main(lambda: recipe.main(argv[1:]))


def predict() -> None:
    """``ltmvo-predict [OPTIONS]``: ``recipes/predict.py``."""
    from recipes.predict import main

    run_main(main)
