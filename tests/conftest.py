"""Shared test setup: hypothesis profiles and the path of the real data beside the project."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, settings

from tests.helpers import ROOT, ran, run_recipe

# CI is a 2-core machine: no per-example deadline (torch's first calls are slow), and a bounded
# number of examples so the whole suite stays well under its time budget.
settings.register_profile("default", deadline=None, max_examples=25, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", deadline=None, max_examples=300, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

# One thread: the tests' tensors are small, where a second thread costs more than it gives, and
# the recipes the tests start in subprocesses then have the other core.
torch.set_num_threads(1)

#: The real test data (a KITTI odometry clip, KITTI and TUM trajectory files): ``$LTMVO_TEST_DATA``,
#: else ``../shared/data`` beside the repository.
SHARED_DATA = Path(os.environ.get("LTMVO_TEST_DATA") or ROOT.parent / "shared" / "data")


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


@dataclass(frozen=True)
class SmokeRun:
    """A recipe's smoke run, once per test session: its ``--out`` folder and its process."""

    out: Path
    proc: subprocess.CompletedProcess


def _smoke_run(out: Path, recipe: str, *flags: str, **options: object) -> SmokeRun:
    proc = ran(run_recipe(recipe, "--preset", "smoke", "--out", str(out), *flags, timeout=600, **options))
    return SmokeRun(out, proc)


@pytest.fixture(scope="session")
def smoke_two_stage(tmp_path_factory) -> SmokeRun:
    """``recipes/two_stage.py --preset smoke`` with TensorBoard logging images every 2 steps, quiet:
    the outputs' tests, the evaluation's and the image log's read it."""
    flags = ("--logger", "tensorboard", "--log-images-every", "2", "--quiet")
    return _smoke_run(tmp_path_factory.mktemp("two_stage") / "run", "two_stage", *flags, threads=2)


@pytest.fixture(scope="session")
def smoke_baseline(tmp_path_factory) -> SmokeRun:
    """``recipes/baseline.py --preset smoke`` as a user runs it (progress bars, Python's default
    warning filters): the outputs' tests, the console's and the warnings' read it."""
    return _smoke_run(tmp_path_factory.mktemp("baseline") / "run", "baseline", python_warnings=None)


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


#: A stage-1 DDP run on two CPU processes (gloo) over four random snippets, ``python SCRIPT OUT``:
#: two devices on this machine, or under torchrun one device on each of two "nodes"
#: (``num_nodes=2``). Each rank writes ``OUT/rank{R}.json``: its ranks, what it saw, its weights' hash.
DDP_STAGE1_SCRIPT = """
import json
import os
import sys
from pathlib import Path

import pytorch_lightning as pl
import torch

from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel
from ltmvo.checkpoints import state_dict_hash
from ltmvo.training.stage1 import Stage1System
from ltmvo.training.trainer import build_trainer
from recipes.experiment.distributed import rank_and_world_size


class Snippets(torch.utils.data.Dataset):
    def __init__(self):
        self.frames = torch.rand(4, 3, 3, 64, 64, generator=torch.Generator().manual_seed(0))

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, i):
        K = torch.tensor([[37.0, 0.0, 31.5], [0.0, 123.0, 31.5], [0.0, 0.0, 1.0]])
        return {"frames": self.frames[i], "K": K, "index": i}


class Report(pl.Callback):
    def __init__(self):
        self.seen = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen += batch["index"].tolist()

    def on_train_end(self, trainer, pl_module):
        report = {
            "world_size": trainer.world_size, "seen": self.seen, "global_step": trainer.global_step,
            "backend": torch.distributed.get_backend(), "initial": INITIAL,
            "parameters": state_dict_hash(dict(pl_module.model.named_parameters())),
            "global_rank": trainer.global_rank, "node_rank": trainer.node_rank, "num_nodes": trainer.num_nodes,
            "distributed": list(rank_and_world_size()),  # what the feature cache splits the sequences by
        }
        Path(sys.argv[1], f"rank{trainer.global_rank}.json").write_text(json.dumps(report))


if __name__ == "__main__":
    devices, num_nodes = (1, 2) if "TORCHELASTIC_RUN_ID" in os.environ else (2, 1)
    config = experiment_preset("baseline", "smoke")
    trainer = build_trainer(config, sys.argv[1], accelerator="cpu", devices=devices, num_nodes=num_nodes,
                            strategy="ddp", max_epochs=1, quiet=True, callbacks=[Report()], logger=False)
    model = VOModel.from_config(config.model)
    INITIAL = state_dict_hash(dict(model.named_parameters()))
    trainer.fit(Stage1System(model, config), torch.utils.data.DataLoader(Snippets(), batch_size=1))
"""


@pytest.fixture
def ddp_stage1_script() -> str:
    """:data:`DDP_STAGE1_SCRIPT`'s source."""
    return DDP_STAGE1_SCRIPT
