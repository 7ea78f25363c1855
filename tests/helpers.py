"""What several test modules share: the repository's root, where the recipes and the README are,
and running a recipe as a user does, and a stand-in for stage 1's trainer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

#: The repository's root (the recipes run from it, as users run them).
ROOT = Path(__file__).resolve().parents[1]


def run_recipe(
    name: str, *args: str, threads: int = 1, python_warnings: str | None = "ignore", timeout: float = 300
) -> subprocess.CompletedProcess:
    """``python recipes/NAME.py ARGS...`` from the root, its output captured; ``threads`` is its
    ``OMP_NUM_THREADS``, ``python_warnings`` its ``PYTHONWARNINGS`` (None: Python's defaults)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    env["OMP_NUM_THREADS"] = str(threads)
    if python_warnings is not None:
        env["PYTHONWARNINGS"] = python_warnings
    command = [sys.executable, str(ROOT / "recipes" / f"{name}.py"), *map(str, args)]
    return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def ran(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    """``proc``, which must have succeeded (else its output's tails name why)."""
    assert proc.returncode == 0, f"recipe failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


def models_stage1_trains(monkeypatch) -> list:
    """Stand in for Lightning in stage 1 (``ltmvo.training.stage1.build_trainer``): the list that
    receives the model of every stage 1 run after this, which then trains nothing."""
    trained: list = []

    class Trainer:
        is_global_zero = False

        def fit(self, system, **kwargs):
            trained.append(system.model)

    monkeypatch.setattr("ltmvo.training.stage1.build_trainer", lambda *a, **k: Trainer())
    return trained
