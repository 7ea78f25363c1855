"""bench/evaluation_cli.py: the evaluation CLI against evo_ape on KITTI 00, reported as a ratio."""

from __future__ import annotations

import math

import pytest
import torch

from bench import evaluation_cli
from bench.common import Options
from bench.run import BENCHMARKS


def test_the_benchmark_times_both_commands_and_reports_their_ratio(shared_data):
    section = evaluation_cli.run(Options(quick=True, device=torch.device("cpu")), repeats=1)
    (ratio,) = section.ratios
    assert ratio.target == "<= 1.5" and math.isfinite(ratio.value) and ratio.value > 0
    ours, evo = (figure.value for figure in section.figures)
    assert ratio.value == pytest.approx(ours / evo)
    assert "evaluation_cli" in BENCHMARKS
