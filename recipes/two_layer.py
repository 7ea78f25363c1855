"""Two-layer ConvLSTM pose net with the memory readout, trained in stage 1 only: L_full with the
second layer's appearance term and cycle consistency, no long-sequence stage (Table 1, third row).

Every test sequence is then streamed through VOSequenceEnv and scored (ATE after Sim(3), KITTI
relative errors) beside the OpenCV geometric baseline.

    python recipes/two_layer.py [--data kitti_odometry --root PATH] [--preset paper|tiny|smoke]
"""

from ltmvo.config import experiment_preset
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.data import build_data
from recipes.experiment.pipeline import prepare_run, run_stage1
from recipes.experiment.report import evaluate_geometric, evaluate_model, plot_losses, summary, write_report

args, _ = parse_recipe_args(recipe_parser(__doc__), "two_layer")
config, out = prepare_run(experiment_preset("two_layer", args.preset), args)
data = build_data(args, config.data)

stage1 = run_stage1(config, data.train, data.test, out, args)

results = evaluate_model(stage1, data.test, "two_layer", quiet=args.quiet, device=args.device, depth=True)
results += evaluate_geometric(data.test, quiet=args.quiet)
write_report(out, results, primary="two_layer")
plot_losses(out, {"stage 1": out / "stage1"})
print(summary(out, results))
