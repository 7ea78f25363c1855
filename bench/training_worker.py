"""One stage-1 training step of the ltmvo tree at ``--root``, timed on request (a :mod:`bench.training` worker).

    python bench/training_worker.py --root TREE --size tiny --inputs DIR

The worker imports ``ltmvo`` from ``TREE`` alone (a git worktree of another commit, or this one),
loads the batch and the initial weights from ``DIR`` (``batch.pt``, ``weights.pt``, written by the
parent with ``weights_only``-safe contents) and answers one line of JSON per command on stdin:

- ``terms``: the loss terms of L_full on the batch with the initial weights, before any step;
- ``step``: seconds of one training step (the model on the augmented frames, L_full on the raw
  ones, backward, and the optimiser that ``Stage1System.configure_optimizers`` builds, after the
  system's ``on_fit_start``);
- ``profile N``: ``torch.profiler``'s operator table (top 15 by self CPU time) over N steps;
- ``quit``.

It uses nothing from ``bench`` (that would import the parent's tree), only torch and the tree's
public API, which has been stable across commits: ``experiment_preset``, ``VOModel``,
``Stage1System``, ``split_batch`` and ``full_objective``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True, help="the ltmvo tree to import")
    parser.add_argument("--size", default="tiny", help="size preset")
    parser.add_argument("--inputs", type=Path, required=True, help="folder with batch.pt and weights.pt")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    sys.path.insert(0, str(args.root.resolve()))

    import torch

    import ltmvo
    from ltmvo.config import experiment_preset
    from ltmvo.losses.objectives import full_objective
    from ltmvo.nn.vo_model import VOModel
    from ltmvo.training.stage1 import Stage1System, split_batch

    if not Path(ltmvo.__file__).resolve().is_relative_to(args.root.resolve()):
        raise SystemExit(f"--root: ltmvo was imported from {ltmvo.__file__}, not from {args.root}")
    torch.set_num_threads(args.threads)
    config = experiment_preset("two_stage", args.size)
    import ltmvo.config as config_module

    # the paper's method: a tree that has deviations from it switches them off, so both trees run one network
    if hasattr(config_module, "without_deviations"):
        config = config_module.without_deviations(config)
    model = VOModel.from_config(config.model).train()
    model.load_state_dict(torch.load(args.inputs / "weights.pt", weights_only=True))
    batch = torch.load(args.inputs / "batch.pt", weights_only=True)
    frames, inputs, K = split_batch(batch)
    system = Stage1System(model, config)
    system.on_fit_start()  # what the tree sets up before training (Lightning's hook; a no-op where unused)
    optimizer = system.configure_optimizers()["optimizer"]

    def objective() -> dict[str, torch.Tensor]:
        outputs = model(inputs)
        return full_objective(frames, outputs.disps, outputs.poses, K, config.loss)

    def step() -> None:
        loss = objective()["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    print(json.dumps({"ready": str(Path(ltmvo.__file__).parent)}), flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == "terms":
            torch.manual_seed(0)  # the auto-mask's tie-breaking noise
            with torch.no_grad():
                print(json.dumps({k: float(v) for k, v in objective().items()}), flush=True)
        elif command == "step":
            start = time.perf_counter()
            step()
            print(json.dumps({"seconds": time.perf_counter() - start}), flush=True)
        elif command.startswith("profile"):
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as profiler:
                for _ in range(int(command.split()[1])):
                    step()
            table = profiler.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)
            print(json.dumps({"table": table}), flush=True)
        elif command == "quit":
            return
        else:
            raise SystemExit(f"unknown command {command!r}")


if __name__ == "__main__":
    main()
