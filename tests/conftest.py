"""Shared test setup: hypothesis profiles and the path of the real data beside the project."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, settings

# CI is a 2-core machine: no per-example deadline (torch's first calls are slow), and a bounded
# number of examples so the whole suite stays well under its time budget.
settings.register_profile("default", deadline=None, max_examples=25, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", deadline=None, max_examples=300, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

torch.set_num_threads(min(2, torch.get_num_threads()))

PROJECT_ROOT = Path(__file__).resolve().parents[1]
#: The real test data (a KITTI odometry clip, KITTI and TUM trajectory files): ``$LTMVO_TEST_DATA``,
#: else ``../shared/data`` beside the repository.
SHARED_DATA = Path(os.environ.get("LTMVO_TEST_DATA") or PROJECT_ROOT.parent / "shared" / "data")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real test data folder, read only, never copied.

    Without it, the tests that read it are skipped outside CI and fail under ``CI=true``.
    """
    if not SHARED_DATA.is_dir():
        message = f"real test data not found at {SHARED_DATA} (set LTMVO_TEST_DATA to point elsewhere)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message)
        pytest.skip(message)
    return SHARED_DATA


@pytest.fixture
def two_rank_script(tmp_path):
    """Run a two-process script (``python SCRIPT OUT``, its own program, since DDP relaunches it) and
    return the ``OUT/rank{0,1}.json`` reports its ranks wrote, plus ``OUT``."""

    def run(source: str) -> tuple[list[dict], Path]:
        script = tmp_path / "two_ranks.py"
        script.write_text(textwrap.dedent(source))
        out = tmp_path / "run"
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
        result = subprocess.run(
            [sys.executable, str(script), str(out)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
        )
        assert result.returncode == 0, result.stderr[-3000:]
        return [json.loads((out / f"rank{r}.json").read_text()) for r in (0, 1)], out

    return run
