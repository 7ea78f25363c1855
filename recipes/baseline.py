"""The baseline: a pair pose net (FlowNet-S encoder on two frames, no recurrence) with the
Monodepth2 depth net, trained with L_A + lambda_1 L_S on 7-frame snippets (Table 1, first row).

Every test sequence is then streamed through VOSequenceEnv and scored (ATE after Sim(3), KITTI
relative errors) beside the OpenCV geometric baseline.

    python recipes/baseline.py [--data kitti_odometry --root PATH] [--preset paper|tiny|smoke]
"""

from recipes.experiment.cli import open_experiment, recipe_parser, run_main


def main(argv: list[str] | None = None) -> None:
    args, _, data, run = open_experiment(recipe_parser(__doc__), "baseline", argv)
    from recipes.experiment.pipeline import evaluate_and_report, run_stage1

    stage1 = run_stage1(args.config, data.train, data.test, run.path, args.trainer, **args.stage1_options)
    print(evaluate_and_report(run, stage1, data.test, "baseline", args.trainer, {"stage 1": run.path / "stage1"}))


if __name__ == "__main__":
    run_main(main)
