"""The baseline: a pair pose net (FlowNet-S encoder on two frames, no recurrence) with the
Monodepth2 depth net, trained with L_A + lambda_1 L_S on 7-frame snippets (Table 1, first row).

Every test sequence is then streamed through VOSequenceEnv and scored (ATE after Sim(3), KITTI
relative errors) beside the OpenCV geometric baseline.

    python recipes/baseline.py [--data kitti_odometry --root PATH] [--preset paper|tiny|smoke]
"""

from ltmvo.config import experiment_preset
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.data import build_data
from recipes.experiment.pipeline import prepare_run, run_stage1
from recipes.experiment.report import evaluate_geometric, evaluate_model, plot_losses, summary, write_report

args, _ = parse_recipe_args(recipe_parser(__doc__), "baseline")
config, out = prepare_run(experiment_preset("baseline", args.preset), args)
data = build_data(args, config.data)

stage1 = run_stage1(config, data.train, data.test, out, args)

results = evaluate_model(stage1, data.test, "baseline", quiet=args.quiet, device=args.device, depth=True)
results += evaluate_geometric(data.test, quiet=args.quiet)
write_report(out, results, primary="baseline")
plot_losses(out, {"stage 1": out / "stage1"})
print(summary(out, results))
