"""The paper's comparison and ablation tables, on the same data.

- Table 1: baseline, one-layer, two-layer (stage 1 only), two-layer + two-stage training;
- supplementary Table 7: the full method without cycle consistency, without pose features,
  without depth features, without the memory buffer;
- supplementary Table 8: stage-2 sequences of 49, 73 and 97 frames;
- rho with L1 instead of L2 (the paper says L2; Monodepth2 uses L1);
- the full method over several seeds (mean +- std).

Each table has the OpenCV geometric baseline as a reference row. Variants that share a stage train
it once (two-layer and two-stage share stage 1; the stage-2 lengths share stage 1 and its cache).

    python recipes/ablations.py [--seeds 0 1 2] [--data kitti_odometry --root PATH] [--preset tiny]
"""

from dataclasses import replace

from recipes.experiment.cli import open_experiment, recipe_parser, run_main

TABLE_1 = {
    "baseline": "Baseline",
    "one_layer": "1-layer ConvLSTM",
    "two_layer": "2-layer ConvLSTM",
    "two_stage": "2-layer + two-stage",
}
TABLE_7 = {
    "two_stage": "Full",
    "no_cycle": "w/o cycle consistency",
    "no_pose_features": "w/o pose features",
    "no_depth_features": "w/o depth features",
    "no_memory": "w/o memory buffer",
}
TABLE_8 = {"stage2_49": "49 frames", "stage2_73": "73 frames", "two_stage": "97 frames"}
NORMS = {"l1": "rho with L1", "two_stage": "rho with L2 (paper)"}


def main(argv: list[str] | None = None) -> None:
    parser = recipe_parser(__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of the full method (mean +- std)")
    args, ns, data, run = open_experiment(parser, "ablations", argv)
    from recipes.experiment.pipeline import run_method
    from recipes.experiment.report import (
        GEOMETRIC,
        evaluate_geometric,
        evaluate_model,
        seed_summary,
        write_report,
        write_table,
    )
    from recipes.experiment.run_folder import closing_summary

    reference = {GEOMETRIC: "Geometric (OpenCV E + RANSAC)"}

    config0 = args.config  # the full method: the run's config.yaml
    out, seed0 = run.path, config0.optim.seed
    variants = dict.fromkeys([*TABLE_1, *TABLE_7, *TABLE_8, *NORMS])
    options = args.stage1_options

    # Train every variant (shared stages once) and stream it through the test sequences.
    runs: dict = {}
    results = []
    for variant in variants:
        checkpoint = run_method(args.variant_config(variant), data, out / variant, args.trainer, runs, **options)
        results += evaluate_model(checkpoint, data.test, variant, quiet=args.quiet, device=args.device, depth=True)
    results += evaluate_geometric(data.test, quiet=args.quiet)

    # The full method over more seeds.
    per_seed = {seed0: [r for r in results if r.method == "two_stage"]}
    for seed in (s for s in ns.seeds if s != seed0):
        config = replace(config0, optim=replace(config0.optim, seed=seed))
        checkpoint = run_method(config, data, out / f"two_stage_seed{seed}", args.trainer, runs, **options)
        per_seed[seed] = evaluate_model(checkpoint, data.test, "two_stage", quiet=args.quiet, device=args.device)

    write_report(out, results, primary="two_stage")
    tables = [
        write_table(out / "table1.md", "Table 1: architectures and training", results, {**TABLE_1, **reference}),
        write_table(out / "table7.md", "Table 7: component ablations", results, {**TABLE_7, **reference}),
        write_table(out / "table8.md", "Table 8: stage-2 sequence length", results, {**TABLE_8, **reference}),
        write_table(out / "table_norm.md", "rho: L1 vs L2", results, {**NORMS, **reference}),
        seed_summary(out / "seeds.md", "2-layer + two-stage over seeds", per_seed),
    ]
    print("\n".join(tables))
    print(closing_summary(run, results))


if __name__ == "__main__":
    run_main(main)
