"""torch.profiler's operator table of the stage-1 step, for this tree and, with ``--against``, another commit.

    python bench/profile_training.py [--against REV] [--size tiny] [--batch 2] [--steps 5]

Each tree runs in its own worker (:mod:`bench.training_worker`) on the same batch and weights, as
in :mod:`bench.training`; after two warm-up steps it profiles ``--steps`` steps and prints the 15
operators with the most self CPU time.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `python bench/profile_training.py` from anywhere

import torch  # noqa: E402

from bench.common import ROOT  # noqa: E402
from bench.training import _Worker, worktree, write_inputs  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", metavar="REV", help="also profile this commit's step")
    parser.add_argument("--size", default="tiny", help="size preset")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with (
        worktree(args.against) if args.against else contextlib.nullcontext() as other,
        tempfile.TemporaryDirectory() as folder,
    ):
        write_inputs(Path(folder), args.size, args.batch)
        trees = {"this tree": ROOT, **({args.against: other} if other else {})}
        for name, tree in trees.items():
            worker = _Worker(tree, args.size, Path(folder), args.threads)
            try:
                for _ in range(2):
                    worker.ask("step")
                print(f"== {name} ({args.size}, batch {args.batch}, {args.steps} steps, {args.threads} thread(s))")
                print(worker.ask(f"profile {args.steps}")["table"])
            finally:
                worker.close()


if __name__ == "__main__":
    main()
