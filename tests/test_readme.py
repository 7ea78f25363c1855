"""README.md: every Python block runs as written (the export block in test_export.py)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from tests.helpers import ROOT

README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)


def _block(first_line: str) -> str:
    (block,) = [b for b in BLOCKS if b.startswith(first_line)]
    return block


def test_every_python_block_is_run_by_a_test():
    run_here = [_block("import torch\n"), _block("import gymnasium as gym\n")]
    run_by_export = [b for b in BLOCKS if "onnxruntime.InferenceSession" in b]
    assert len(BLOCKS) == len(run_here) + len(run_by_export) and len(run_by_export) == 1


def test_the_warping_block_runs_and_gives_a_loss_map():
    namespace: dict = {}
    exec(compile(_block("import torch\n"), "README.md", "exec"), namespace)
    assert namespace["warped"].shape == (2, 3, 64, 128) and namespace["loss_map"].shape == (2, 1, 64, 128)
    assert torch.isfinite(namespace["loss_map"]).all() and namespace["valid"].any()


def test_the_gymnasium_block_runs_the_shipped_model(capsys):
    namespace: dict = {}
    exec(compile(_block("import gymnasium as gym\n"), "README.md", "exec"), namespace)
    metrics = namespace["info"]["metrics"]
    assert np.isfinite(metrics["ate_m"]) and metrics["num_poses"] == 200
    assert "ate_m" in capsys.readouterr().out


@pytest.mark.parametrize("line", [line for line in README.splitlines() if "python -m ltmvo.evaluation" in line])
def test_the_evaluation_cli_examples_give_json_a_path(line):
    if "--json" in line:
        assert re.search(r"--json \S+", line), line
