"""The real test data: skipped with a reason outside CI when absent, a failure under CI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT

TEST = "tests/evaluation/test_metrics.py::test_kitti_errors_short_path_gives_nan_not_an_error"


def _run(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["LTMVO_TEST_DATA"] = str(tmp_path / "no-such-folder")
    if ci is not None:
        env["CI"] = ci
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", TEST],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize("ci", [None, "false"])
def test_missing_data_skips_naming_the_folder_and_the_variable_outside_ci(tmp_path, ci):
    result = _run(tmp_path, ci)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 skipped" in result.stdout
    assert str(tmp_path / "no-such-folder") in result.stdout and "LTMVO_TEST_DATA" in result.stdout


def test_missing_data_fails_under_ci(tmp_path):
    result = _run(tmp_path, "true")
    assert result.returncode == 1 and "1 error" in result.stdout, result.stdout + result.stderr
    assert "real test data not found" in result.stdout
