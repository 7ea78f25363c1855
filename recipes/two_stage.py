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

from recipes.experiment.cli import open_experiment, recipe_parser, run_main


def main(argv: list[str] | None = None) -> None:
    args, _, data, run = open_experiment(recipe_parser(__doc__), "two_stage", argv)
    from recipes.experiment.pipeline import evaluate_and_report, run_feature_cache, run_stage1, run_stage2

    config, out = args.config, run.path

    # Stage 1: short snippets, all networks, L_full.
    stage1 = run_stage1(config, data.train, data.test, out, args.trainer, **args.stage1_options)

    # Stage 2: pre-extract the frozen features once, then train the second layer on long sequences
    # of this run's own training sequences.
    cache = run_feature_cache(stage1, config, data.train, out, args.trainer)
    names = [source.name for source in data.train]
    stage2 = run_stage2(
        stage1, cache, config, out, args.trainer, sequences=names, validation=data.test, resume=args.resume
    )

    # Evaluation: stream every test sequence through the environment, as a deployed VO would run.
    stages = {"stage 1": out / "stage1", "stage 2": out / "stage2"}
    print(evaluate_and_report(run, stage2, data.test, "two_stage", args.trainer, stages))


if __name__ == "__main__":
    run_main(main)
