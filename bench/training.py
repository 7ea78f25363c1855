"""Training throughput: the stage-1 step of this tree, and its speed-up over another commit's.

    python bench/run.py --only training [--against REV]

Each tree's step runs in a worker process of its own (:mod:`bench.training_worker`), which imports
``ltmvo`` from that tree alone; with ``--against REV`` the other tree is a temporary
``git worktree`` of REV. Both workers start from the same weights on the same batch (written here),
and their steps are timed interleaved, one step of each in turn with the order alternating, so
that load from other processes touches both alike. Before the first step each worker reports the
loss terms of L_full with the initial weights: they must agree within 1e-5 relative, or the
speed-up compares different computations. A tree with deviations from the paper
(``ltmvo.config.without_deviations``) switches them off for the comparison.

Two sizes: the tiny preset's step (batch 2 x 7 frames at 64 x 128), and the paper's size at batch
1 (7 frames at 640 x 192, width 1.0), which a CPU can run. The speed-up printed is REV's median
step time over this tree's.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import torch

from bench.common import ROOT, Figure, Options, Ratio, Section, median, snippet_batch

WORKER = Path(__file__).resolve().parent / "training_worker.py"
# relative agreement of the two trees' loss terms on the same batch and weights
TERMS_RTOL = 1e-5
# (size, batch, timed steps, warm-up steps, target speed-up, quick-mode steps)
CASES = (("tiny", 2, 20, 3, 2.0, 4), ("paper", 1, 5, 1, 1.3, 1))


class _Worker:
    """A running :mod:`bench.training_worker` over one tree."""

    def __init__(self, tree: Path, size: str, inputs: Path, threads: int) -> None:
        command = [
            sys.executable,
            str(WORKER),
            "--root",
            str(tree),
            "--size",
            size,
            "--inputs",
            str(inputs),
            "--threads",
            str(threads),
        ]
        self.process = subprocess.Popen(command, cwd=tree, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.imported_from = self._read()["ready"]

    def ask(self, command: str) -> dict:
        assert self.process.stdin is not None
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        return self._read()

    def _read(self) -> dict:
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"training worker exited with {self.process.wait()} (its stderr is above)")
        return json.loads(line)

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                assert self.process.stdin is not None
                self.process.stdin.write("quit\n")
                self.process.stdin.close()
        self.process.wait(timeout=30)


@contextlib.contextmanager
def worktree(revision: str) -> Iterator[Path]:
    """A detached ``git worktree`` of ``revision`` in a temporary folder, removed afterwards."""
    folder = Path(tempfile.mkdtemp(prefix="ltmvo-against-"))
    tree = folder / "tree"
    try:
        done = subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), revision], capture_output=True, text=True
        )
        if done.returncode != 0:
            raise ValueError(f"--against {revision}: git worktree add failed: {done.stderr.strip()}")
        yield tree
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)
        with contextlib.suppress(OSError):
            folder.rmdir()


def write_inputs(folder: Path, size: str, batch: int) -> None:
    """The batch and the initial weights both workers load (the paper's method, deviations off)."""
    from ltmvo.config import experiment_preset, without_deviations
    from ltmvo.nn.vo_model import VOModel

    config = without_deviations(experiment_preset("two_stage", size))
    torch.manual_seed(0)
    model = VOModel.from_config(config.model)
    torch.save(model.state_dict(), folder / "weights.pt")
    data = snippet_batch(batch, config.data.snippet_length, config.data.height, config.data.width, torch.device("cpu"))
    torch.save(data, folder / "batch.pt")


def compare_steps(
    trees: dict[str, Path], size: str, batch: int, steps: int, warmup: int, threads: int
) -> tuple[dict[str, list[float]], dict[str, dict[str, float]], dict[str, str]]:
    """Interleaved step times (seconds) of each tree, their loss terms, and where each imported ltmvo."""
    with tempfile.TemporaryDirectory(prefix="ltmvo-train-bench-") as folder:
        write_inputs(Path(folder), size, batch)
        workers = {name: _Worker(tree, size, Path(folder), threads) for name, tree in trees.items()}
        try:
            terms = {name: w.ask("terms") for name, w in workers.items()}
            times: dict[str, list[float]] = {name: [] for name in workers}
            order = list(workers)
            for i in range(warmup + steps):
                for name in order if i % 2 == 0 else order[::-1]:
                    seconds = workers[name].ask("step")["seconds"]
                    if i >= warmup:
                        times[name].append(seconds)
            return times, terms, {name: w.imported_from for name, w in workers.items()}
        finally:
            for w in workers.values():
                w.close()


def terms_disagreement(a: dict[str, float], b: dict[str, float]) -> tuple[float, list[str]]:
    """The largest relative difference over the terms both have, and the terms only one has."""
    shared = sorted(set(a) & set(b))
    worst = max((abs(a[k] - b[k]) / max(abs(a[k]), 1e-12) for k in shared), default=float("nan"))
    return worst, sorted(set(a) ^ set(b))


def run(options: Options) -> Section:
    section = Section("training")
    if options.device.type != "cpu":
        section.notes.append("the workers time the step on the CPU; a GPU step is measured by the efficiency section")
    threads = torch.get_num_threads()
    against = options.against
    cases = [(s, b, q if options.quick else n, 1 if options.quick else w, t) for s, b, n, w, t, q in CASES]
    with worktree(against) if against else contextlib.nullcontext() as other:
        trees = {"this tree": ROOT} if other is None else {against: other, "this tree": ROOT}
        for size, batch, steps, warmup, target in cases:
            times, terms, origins = compare_steps(trees, size, batch, steps, warmup, threads)
            ours = median(times["this tree"])
            label = f"{size} step, batch {batch}"
            section.figures.append(Figure(f"{label}: this tree", ours, "s", f"median of {steps}, {threads} thread(s)"))
            if other is None:
                continue
            theirs = median(times[against])
            section.figures.append(Figure(f"{label}: {against}", theirs, "s", f"ltmvo from {origins[against]}"))
            worst, unmatched = terms_disagreement(terms[against], terms["this tree"])
            agree = worst <= TERMS_RTOL and not unmatched
            note = f"loss terms agree within {worst:.1e} relative" + (
                "" if agree else " (NOT within 1e-5: different computations)"
            )
            if unmatched:
                note += f"; terms of one tree only: {unmatched}"
            section.ratios.append(
                Ratio(
                    f"{size} step: {against} / this tree",
                    theirs / ours if agree else float("nan"),
                    f">= {target}",
                    note,
                )
            )
            print(f"training step speed-up vs {against} ({size}, batch {batch}): {theirs / ours:.2f}", file=sys.stderr)
            if size == "tiny":
                print(f"training step speed-up vs {against}: {theirs / ours:.2f}", flush=True)
    return section
