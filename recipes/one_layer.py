"""One-layer ConvLSTM pose net: the first layer alone predicts T_{t-1->t} with its hidden state
carried through the snippet, trained with L_A + lambda_1 L_S (Table 1, second row).

Every test sequence is then streamed through VOSequenceEnv and scored (ATE after Sim(3), KITTI
relative errors) beside the OpenCV geometric baseline.

    python recipes/one_layer.py [--data kitti_odometry --root PATH] [--preset paper|tiny|smoke]
"""

from recipes.experiment.cli import open_experiment, recipe_parser, run_main


def main(argv: list[str] | None = None) -> None:
    args, _, data, run = open_experiment(recipe_parser(__doc__), "one_layer", argv)
    from recipes.experiment.pipeline import evaluate_and_report, run_stage1

    stage1 = run_stage1(args.config, data.train, data.test, run.path, args.trainer, **args.stage1_options)
    print(evaluate_and_report(run, stage1, data.test, "one_layer", args.trainer, {"stage 1": run.path / "stage1"}))


if __name__ == "__main__":
    run_main(main)
