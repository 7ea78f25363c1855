"""Evaluate a trained checkpoint on any source: trajectory files, metrics, plots.

Streams every test sequence through VOSequenceEnv with the checkpoint as the agent, scores it as
the paper does (ATE after Sim(3) alignment, KITTI relative errors, snippet ATE; single-view depth
with --depth where ground truth exists), beside the OpenCV geometric baseline.

    python recipes/evaluate.py --checkpoint runs/two_stage-tiny/stage2/stage2.pt
    python recipes/evaluate.py --checkpoint CKPT --data kitti_odometry --root PATH --test 09,10
"""

from pathlib import Path

from ltmvo.training.checkpoints import load_checkpoint
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.data import build_data
from recipes.experiment.report import evaluate_geometric, evaluate_model, summary, write_report

parser = recipe_parser(__doc__)
parser.add_argument("--checkpoint", type=Path, required=True, help="an ltmvo checkpoint (.pt) or a Lightning .ckpt")
args, _ = parse_recipe_args(parser, "evaluate")
config = load_checkpoint(args.checkpoint).config
data = build_data(args, config.data)
args.out.mkdir(parents=True, exist_ok=True)

results = evaluate_model(
    args.checkpoint, data.test, config.name, quiet=args.quiet, device=args.device, depth=args.depth
)
results += evaluate_geometric(data.test, quiet=args.quiet)
write_report(args.out, results, primary=config.name)
print(summary(args.out, results))
