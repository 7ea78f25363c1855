"""The paper's full method: two-layer ConvLSTM pose net, trained in two stages (Table 1, last row).

Stage 1 trains depth and pose nets jointly on 7-frame snippets with L_full (appearance, smoothness,
the second layer's appearance from the first frame, and cycle consistency between the layers).
Stage 2 freezes everything but the second layer, caches the frozen parts' outputs once, and trains
the second layer on 97-frame sequences with L_long. Then every test sequence is streamed through
VOSequenceEnv and scored as the paper does (ATE after Sim(3), KITTI relative errors), beside the
OpenCV geometric baseline.

    python recipes/two_stage.py                                   # built-in synthetic benchmark
    python recipes/two_stage.py --data kitti_odometry --root /data/kitti/odometry --preset paper
"""

from ltmvo.config import experiment_preset
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from recipes.experiment.data import build_data
from recipes.experiment.pipeline import prepare_run, run_feature_cache, run_stage1, run_stage2
from recipes.experiment.report import evaluate_geometric, evaluate_model, plot_losses, summary, write_report

args, _ = parse_recipe_args(recipe_parser(__doc__), "two_stage")
config, out = prepare_run(experiment_preset("two_stage", args.preset), args)
data = build_data(args, config.data)

# Stage 1: short snippets, all networks, L_full.
stage1 = run_stage1(config, data.train, data.test, out, args)

# Stage 2: pre-extract the frozen features once, then train the second layer on long sequences.
cache = run_feature_cache(stage1, config, data.train, out, args)
stage2 = run_stage2(stage1, cache, config, out, args)

# Evaluation: stream every test sequence through the environment, as a deployed VO would run.
results = evaluate_model(stage2, data.test, "two_stage", quiet=args.quiet, device=args.device, depth=True)
results += evaluate_geometric(data.test, quiet=args.quiet)
write_report(out, results, primary="two_stage")
plot_losses(out, {"stage 1": out / "stage1", "stage 2": out / "stage2"})
print(summary(out, results))
