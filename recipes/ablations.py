"""The paper's comparison and ablation tables, on the same data.

- Table 1: baseline, one-layer, two-layer (stage 1 only), two-layer + two-stage training;
- supplementary Table 7: the full method without cycle consistency, without pose features,
  without depth features, without the memory buffer;
- supplementary Table 8: stage-2 sequences of 49, 73 and 97 frames;
- rho with L1 instead of L2 (the paper says L2; Monodepth2 uses L1);
- Table 1's rows over several seeds (mean +- std).

Each table has the OpenCV geometric baseline as a reference row. Variants that share a stage train
it once (two-layer and two-stage share stage 1; the stage-2 lengths share stage 1 and its cache).
``--variants`` runs some of the rows; with ``--resume`` a variant whose stages finished in an
earlier run is kept and only scored again, so a table can be filled one run at a time.

    python recipes/ablations.py [--seeds 0 1 2] [--data kitti_odometry --root PATH] [--preset tiny]
    python recipes/ablations.py --variants two_stage stage2_49 stage2_73 --out runs/ablations --resume
"""

from dataclasses import replace
from pathlib import Path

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
VARIANTS = list(dict.fromkeys([*TABLE_1, *TABLE_7, *TABLE_8, *NORMS]))


def main(argv: list[str] | None = None) -> None:
    parser = recipe_parser(__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of Table 1's rows (mean +- std)")
    parser.add_argument(
        "--variants", nargs="+", choices=VARIANTS, default=VARIANTS, help="the rows to run (default: every table's)"
    )
    args, ns, data, run = open_experiment(parser, "ablations", argv)
    from recipes.experiment.pipeline import run_method, stage1_key, write_evaluation
    from recipes.experiment.report import (
        GEOMETRIC,
        evaluate_geometric,
        evaluate_model,
        seed_summary,
        write_table,
    )
    from recipes.experiment.run_folder import closing_summary

    reference = {GEOMETRIC: "Geometric (OpenCV E + RANSAC)"}

    out, seed0 = run.path, args.config.optim.seed  # args.config: the full method, the run's config.yaml
    variants = list(dict.fromkeys(ns.variants))  # in the order asked
    rows = [v for v in TABLE_1 if v in variants]
    seeds = [seed0, *(s for s in ns.seeds if s != seed0)]
    options = args.stage1_options

    # Every (variant, seed) of the tables, selected or not, and where each trains: a stage 1 that
    # variants share lives in the folder of the first of them in table order, so that a resumed
    # run finds it whichever rows it runs.
    configs, folders, homes = {}, {}, {}
    for seed in seeds:
        for variant in VARIANTS if seed == seed0 else TABLE_1:
            config = args.variant_config(variant)
            configs[variant, seed] = replace(config, optim=replace(config.optim, seed=seed))
            folders[variant, seed] = out / (variant if seed == seed0 else f"{variant}_seed{seed}")
            homes.setdefault(stage1_key(configs[variant, seed]), folders[variant, seed])
    runs: dict = {}

    def train(variant: str, seed: int) -> Path:
        config = configs[variant, seed]
        home = homes[stage1_key(config)]
        return run_method(config, data, folders[variant, seed], args.trainer, runs, stage1_dir=home, **options)

    def score(variant: str, seed: int) -> list:
        """Train (variant, seed), or keep what a resumed run finished, and stream the test sequences."""
        checkpoint = train(variant, seed)
        return evaluate_model(checkpoint, data.test, variant, quiet=args.quiet, device=args.device, depth=True)

    per_seed: dict[str, dict[int, list]] = {TABLE_1[v]: {} for v in rows}

    def report() -> str:
        """Every table from what has been scored so far: a stopped run keeps its finished rows."""
        write_evaluation(out, results, primary="two_stage")  # swapped in whole: a kill keeps the earlier one
        tables = [
            write_table(out / "table1.md", "Table 1: architectures and training", results, {**TABLE_1, **reference}),
            write_table(out / "table7.md", "Table 7: component ablations", results, {**TABLE_7, **reference}),
            write_table(out / "table8.md", "Table 8: stage-2 sequence length", results, {**TABLE_8, **reference}),
            write_table(out / "table_norm.md", "rho: L1 vs L2", results, {**NORMS, **reference}),
            seed_summary(out / "seeds.md", "Table 1 over seeds", {k: v for k, v in per_seed.items() if v}),
        ]
        return "\n".join(tables)

    # Train every variant in the order asked (shared stages once), stream it through the test
    # sequences, and rewrite the tables.
    results = evaluate_geometric(data.test, quiet=args.quiet)
    for variant in variants:
        scored = score(variant, seed0)
        results += scored
        if variant in rows:
            per_seed[TABLE_1[variant]][seed0] = scored
        report()

    # Table 1's rows over more seeds; each seed's run keeps its own report.
    for seed in seeds[1:]:
        for variant in rows:
            scored = score(variant, seed)
            write_evaluation(folders[variant, seed], scored, primary=variant)
            per_seed[TABLE_1[variant]][seed] = scored
            report()
    print(report())
    print(closing_summary(run, results))


if __name__ == "__main__":
    run_main(main)
