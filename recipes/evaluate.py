"""Evaluate a trained checkpoint on any source: trajectory files, metrics, plots.

Streams every test sequence through VOSequenceEnv with the checkpoint as the agent, scores it as
the paper does (ATE after Sim(3) alignment, KITTI relative errors, snippet ATE; single-view depth
with --depth where ground truth exists), beside the OpenCV geometric baseline.

    python recipes/evaluate.py --checkpoint runs/two_stage-tiny/stage2/stage2.pt
    python recipes/evaluate.py --checkpoint CKPT --data kitti_odometry --root PATH --test 09,10
"""

from dataclasses import replace
from pathlib import Path

from recipes.experiment.cli import parse_recipe_args, recipe_parser, run_main, usage_error


def main(argv: list[str] | None = None) -> None:
    parser = recipe_parser(__doc__, config=False)
    parser.add_argument("--checkpoint", type=str, required=True, help="an ltmvo checkpoint (.pt) or a Lightning .ckpt")
    args, _ = parse_recipe_args(parser, "evaluate", argv)
    # imported once the command line is parsed, so that --help needs neither torch nor Lightning
    from ltmvo.checkpoints import load_checkpoint
    from recipes.experiment.data import build_data
    from recipes.experiment.report import evaluate_geometric, evaluate_model, write_report
    from recipes.experiment.run_folder import EVALUATION_OUTPUTS, closing_summary, open_output

    checkpoint = Path(args.checkpoint)
    if not checkpoint.is_file():
        usage_error(f"--checkpoint: {checkpoint} is not a file")
    config = load_checkpoint(checkpoint).config
    # the checkpoint's working size, this command line's frames
    data = build_data(args, replace(config.data, **args.overrides["data"]))
    # written beside an earlier evaluation and swapped in at the end; a training run there is refused
    with open_output(args.out, EVALUATION_OUTPUTS, overwrite=args.overwrite, what="evaluation") as (run, stage):
        results = evaluate_model(
            checkpoint, data.test, config.name, quiet=args.quiet, device=args.device, depth=args.depth
        )
        results += evaluate_geometric(data.test, quiet=args.quiet)
        write_report(stage, results, primary=config.name)
    print(closing_summary(run, results))


if __name__ == "__main__":
    run_main(main)
