"""A stage-1 run killed and resumed ends as an uninterrupted one; checkpoint naming; the run log."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import pytest
import pytorch_lightning as pl
import torch
import yaml

from envs.snippets import SnippetDataModule
from envs.sources.synthetic import SyntheticSource
from ltmvo.checkpoints import load_checkpoint
from ltmvo.config import ExperimentConfig, experiment_preset
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.run_log import RunLog, read_rows
from ltmvo.training.stage1 import Stage1System
from ltmvo.training.trainer import build_trainer, checkpoint_dir, last_checkpoint


class Killed(RuntimeError):
    pass


class KillAt(pl.Callback):
    """Raises before training step ``step``, as a kill at that step would end the process."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            raise Killed(f"killed at step {self.step}")


@pytest.fixture(scope="module")
def source() -> SyntheticSource:
    return SyntheticSource(seed=3, length=13, height=64, width=64)


@pytest.fixture(scope="module")
def config() -> ExperimentConfig:
    cfg = experiment_preset("baseline", "smoke")  # 3 steps per epoch, 2 epochs, augmented, batch 1
    return replace(cfg, data=replace(cfg.data, snippet_length=3))


def _fit(
    config, source, out: Path, *, kill_at: int | None = None, max_steps: int = -1, resume: bool = False
) -> VOModel:
    callbacks = [] if kill_at is None else [KillAt(kill_at)]
    per_epoch = config.optim.steps_per_epoch
    trainer = build_trainer(
        config, out, steps_per_epoch=per_epoch, max_steps=max_steps, quiet=True, callbacks=callbacks
    )
    torch.manual_seed(config.optim.seed)
    model = VOModel.from_config(config.model)
    data = SnippetDataModule(
        [source], snippet_length=config.data.snippet_length, batch_size=1, augment=config.data.augment
    )
    ckpt = last_checkpoint(out) if resume else None
    trainer.fit(Stage1System(model, config), datamodule=data, ckpt_path=ckpt, weights_only=True)
    return model


def _train_rows(out: Path) -> list[dict[str, str]]:
    (path,) = sorted(out.glob("logs/version_*/metrics.csv"))
    return [row for row in read_rows(path) if row.get("train/total")]


@pytest.mark.parametrize("how", ["killed at step 4", "stopped after step 3"])
def test_a_resumed_run_ends_as_an_uninterrupted_one(tmp_path, source, config, how):
    steps = config.optim.epochs * config.optim.steps_per_epoch
    straight = _fit(config, source, tmp_path / "straight")

    if how.startswith("killed"):
        with pytest.raises(Killed):
            _fit(config, source, tmp_path / "split", kill_at=4)  # the last checkpoint is after step 3
        logged = ["0", "1", "2", "3"]  # step 3 ran past the checkpoint, and its row is on disk
    else:
        _fit(config, source, tmp_path / "split", max_steps=3)
        logged = ["0", "1", "2"]
    assert load_checkpoint(last_checkpoint(tmp_path / "split")).state_dict  # an ltmvo-readable checkpoint
    assert [row["step"] for row in _train_rows(tmp_path / "split")] == logged
    resumed = _fit(config, source, tmp_path / "split", resume=True)

    a, b = straight.state_dict(), resumed.state_dict()
    assert a.keys() == b.keys()
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
    rows = _train_rows(tmp_path / "split")
    assert [int(row["step"]) for row in rows] == list(range(steps))  # each step once, step 3 not twice
    assert rows == _train_rows(tmp_path / "straight")  # the same losses, bit for bit as logged
    assert [p.name for p in (tmp_path / "split" / "logs").iterdir()] == ["version_0"]


def test_last_ckpt_is_this_runs_and_never_versioned(tmp_path, source, config):
    folder = checkpoint_dir(tmp_path)
    folder.mkdir(parents=True)
    (folder / "last.ckpt").write_bytes(b"another run's checkpoint")
    one_epoch = replace(config, optim=replace(config.optim, epochs=1))
    _fit(one_epoch, source, tmp_path)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["epoch=0-step=3.ckpt", "last.ckpt"]
    assert last_checkpoint(tmp_path) == folder / "last.ckpt"
    assert torch.load(folder / "last.ckpt", weights_only=True)["global_step"] == 3

    # without last.ckpt: the epoch checkpoint of the largest step; a versioned copy is never picked
    (folder / "last.ckpt").rename(folder / "last-v1.ckpt")
    (folder / "epoch=0-step=3.ckpt").rename(folder / "epoch=3-step=12.ckpt")
    (folder / "epoch=1-step=4.ckpt").write_bytes(b"")
    assert last_checkpoint(tmp_path) == folder / "epoch=3-step=12.ckpt"
    for path in list(folder.iterdir()):
        if path.name != "last-v1.ckpt":
            path.unlink()
    assert last_checkpoint(tmp_path) is None
    assert last_checkpoint(tmp_path / "nowhere") is None


def test_run_log_keeps_earlier_rows_and_drops_rows_past_a_step(tmp_path):
    first = RunLog(tmp_path)
    first.log_metrics({"loss": 1.0}, step=0)
    first.log_metrics({"loss": 0.5}, step=1)
    first.save()
    path = Path(first.log_dir) / "metrics.csv"
    second = RunLog(tmp_path)
    assert second.version == 1  # a new run gets a new version
    second.continue_version(first.version, 1)  # a resume from step 1
    assert not (tmp_path / "logs" / "version_1").exists()
    second.log_metrics({"loss": 0.25, "lr": 0.1}, step=1)
    second.save()
    with path.open(newline="") as handle:
        assert list(csv.reader(handle)) == [["loss", "lr", "step"], ["1.0", "", "0"], ["0.25", "0.1", "1"]]
    second.log_hyperparams({"config": {"size": (64, 64)}, "root": Path("/data")})
    hparams = yaml.safe_load((path.parent / "hparams.yaml").read_text())
    assert hparams == {"config": {"size": [64, 64]}, "root": "PosixPath('/data')"}  # plain YAML, always
    assert sorted(p.name for p in path.parent.iterdir()) == ["hparams.yaml", "metrics.csv"]  # no temporary file


_DDP_SCRIPT = '''
"""Stage 1 from SnippetDataModule under DDP on two CPU processes; each rank reports what it drew."""
import json
import sys
from dataclasses import replace
from pathlib import Path

import pytorch_lightning as pl

from envs.snippets import SnippetDataModule
from envs.sources.synthetic import SyntheticSource
from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.stage1 import Stage1System
from ltmvo.training.trainer import build_trainer


class Report(pl.Callback):
    def __init__(self):
        self.seen = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen.append([int(batch["start"][0]), bool(batch["flipped"][0])])

    def on_train_end(self, trainer, pl_module):
        sampler = trainer.train_dataloader.sampler
        report = {"seen": self.seen, "sampler": type(sampler).__name__, "replicas": sampler.num_replicas}
        Path(sys.argv[1], f"rank{trainer.global_rank}.json").write_text(json.dumps(report))


if __name__ == "__main__":
    config = experiment_preset("baseline", "smoke")
    config = replace(config, data=replace(config.data, snippet_length=3))
    trainer = build_trainer(config, sys.argv[1], devices=2, strategy="ddp", max_epochs=2, steps_per_epoch=2,
                            quiet=True, callbacks=[Report()], logger=False)
    data = SnippetDataModule([SyntheticSource(seed=3, length=10, height=64, width=64)], snippet_length=3,
                             batch_size=1)
    trainer.fit(Stage1System(VOModel.from_config(config.model), config), datamodule=data)
'''


# in the default run: the seeded sampler in one process (the tests above) and DDP's split of the data
# (tests/training/test_stage1.py)
@pytest.mark.slow
def test_ddp_keeps_the_seeded_sampler_and_splits_its_items(two_rank_script):
    reports, _ = two_rank_script(_DDP_SCRIPT)
    assert all(r["sampler"] == "SeededSampler" and r["replicas"] == 2 for r in reports)  # not replaced by Lightning
    starts = [[start for start, _ in r["seen"]] for r in reports]
    assert all(len(s) == 4 for s in starts)
    for epoch in (slice(0, 2), slice(2, 4)):  # each epoch's items are split between the ranks
        assert not set(starts[0][epoch]) & set(starts[1][epoch])
