"""Stage1System and build_trainer: variants, logging, validation, clipping, resume, DDP on CPUs."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import pytest
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader

from envs.snippets import SnippetDataset
from envs.sources.synthetic import SyntheticSource
from ltmvo.checkpoints import load_checkpoint, state_dict_hash
from ltmvo.config import ConfigError, ExperimentConfig, experiment_preset, load_config
from ltmvo.errors import ShapeError
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.stage1 import Stage1System, split_batch
from ltmvo.training.trainer import build_trainer

SECOND_LAYER_TERMS = {"train/appearance_abs", "train/cycle"}
FIRST_LAYER_TERMS = {"train/appearance", "train/smoothness", "train/total"}


@pytest.fixture(scope="module")
def source() -> SyntheticSource:
    return SyntheticSource(seed=1, length=7, height=64, width=64)


def _config(variant: str, **optim) -> ExperimentConfig:
    """The smoke preset with 3-frame snippets (the fewest L_A accepts), to keep CPU steps short."""
    cfg = experiment_preset(variant, "smoke")
    return replace(cfg, data=replace(cfg.data, snippet_length=3, batch_size=1), optim=replace(cfg.optim, **optim))


def _loader(source, *, step: int, augment: bool = False) -> DataLoader:
    return DataLoader(SnippetDataset([source], 3, step=step, augment=augment), batch_size=1, shuffle=False)


def _metrics(out_dir: Path) -> list[dict[str, str]]:
    (path,) = sorted(out_dir.glob("logs/version_*/metrics.csv"))
    with path.open() as handle:
        return list(csv.DictReader(handle))


class _GradNorm(pl.Callback):
    """The gradients' global norm after each optimiser step (as clipped, before the next zeroing)."""

    def __init__(self) -> None:
        self.norms: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        grads = [p.grad for p in pl_module.parameters() if p.grad is not None]
        self.norms.append(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])).item())


@pytest.mark.parametrize("variant", ["baseline", "one_layer", "two_layer"])
def test_variants_train_and_log_their_terms(tmp_path, source, variant):
    config = _config(variant)
    trainer = build_trainer(config, tmp_path, max_steps=2, quiet=True, callbacks=[norms := _GradNorm()])
    model = VOModel.from_config(config.model)
    before = {name: state_dict_hash(dict(part.named_parameters())) for name, part in model.named_children()}
    trainer.fit(Stage1System(model, config), train_dataloaders=_loader(source, step=2, augment=True))
    assert trainer.global_step == 2

    rows = [r for r in _metrics(tmp_path) if r.get("train/total")]
    assert len(rows) == 2
    logged = {k for k, v in rows[0].items() if k.startswith("train/") and v}
    expected = FIRST_LAYER_TERMS | (SECOND_LAYER_TERMS if variant == "two_layer" else set())
    assert logged == expected
    assert all(math.isfinite(float(r[k])) for r in rows for k in expected)
    for name, part in model.named_children():  # both networks learn
        assert state_dict_hash(dict(part.named_parameters())) != before[name], name
    assert all(n > 0 for n in norms.norms)

    assert load_config(tmp_path / "config.yaml") == config
    loaded = load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")
    assert loaded.stage == 1 and loaded.config == config
    assert state_dict_hash(loaded.state_dict) == state_dict_hash(model.state_dict())


def test_validation_step_logs_the_snippet_objective(tmp_path, source):
    config = _config("two_layer")
    trainer = build_trainer(config, tmp_path, max_epochs=1, quiet=True, logger=False)
    system = Stage1System(VOModel.from_config(config.model), config)
    trainer.fit(system, train_dataloaders=_loader(source, step=4), val_dataloaders=_loader(source, step=4))
    metrics = trainer.callback_metrics
    assert {"val/appearance", "val/smoothness", "val/appearance_abs", "val/cycle", "val/total"} <= set(metrics)
    assert math.isfinite(metrics["val/total"].item()) and metrics["val/total"] > 0


def test_the_second_layer_alone_holds_frame_0s_depth_in_l_a_abs(monkeypatch):
    config = experiment_preset("two_layer", "tiny")
    assert not config.loss.automask and not config.model.second_layer_input_gradient
    seen = []
    monkeypatch.setattr(
        "ltmvo.training.stage1.full_objective",
        lambda *args, **kwargs: seen.append(kwargs["anchor_depth_gradient"]) or {"total": torch.zeros(())},
    )
    batch = {"frames": torch.rand(1, 3, 3, 64, 128), "K": torch.eye(3)[None]}
    for gradient in (False, True):
        changed = replace(config, model=replace(config.model, second_layer_input_gradient=gradient))
        Stage1System(VOModel.from_config(changed.model), changed)._shared_step(batch, "train")
    assert seen == [False, True]


def test_gradient_clipping_comes_from_the_config(tmp_path, source):
    config = _config("baseline", gradient_clip=1e-4)
    trainer = build_trainer(config, tmp_path, max_steps=2, quiet=True, logger=False, callbacks=[norms := _GradNorm()])
    trainer.fit(Stage1System(VOModel.from_config(config.model), config), train_dataloaders=_loader(source, step=2))
    # unclipped gradients are orders of magnitude larger (test_variants_train_and_log_their_terms)
    assert len(norms.norms) == 2 and all(0 < n <= 1e-4 * (1 + 1e-4) for n in norms.norms)


def test_resume_from_last_ckpt_equals_an_uninterrupted_run(tmp_path, source):
    # the learning rate drops after epoch 1, so the resumed run must restore the scheduler too
    config = _config("two_layer", lr_drop_epoch=1, lr_drop_factor=0.1, epochs=2)

    def fit(out_dir: Path, epochs: int, ckpt: Path | None = None) -> tuple[VOModel, pl.Trainer]:
        trainer = build_trainer(config, out_dir, max_epochs=epochs, quiet=True, logger=False)
        model = VOModel.from_config(config.model)
        trainer.fit(
            Stage1System(model, config), train_dataloaders=_loader(source, step=4), ckpt_path=ckpt, weights_only=True
        )
        return model, trainer

    straight, t_straight = fit(tmp_path / "straight", 2)
    fit(tmp_path / "split", 1)
    last = tmp_path / "split" / "checkpoints" / "last.ckpt"
    first_half = state_dict_hash(load_checkpoint(last).state_dict)
    resumed, t_resumed = fit(tmp_path / "split", 2, last)

    assert t_straight.global_step == t_resumed.global_step == 4
    for trainer in (t_straight, t_resumed):
        assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(config.optim.lr * 0.1)
    a, b = straight.state_dict(), resumed.state_dict()
    assert a.keys() == b.keys()
    mismatched = [k for k in a if not torch.equal(a[k], b[k])]
    assert not mismatched, mismatched[:5]
    assert first_half != state_dict_hash(a)  # the second epoch did train


def test_system_checks_and_plain_hyperparameters():
    config = _config("two_layer", gradient_clip=None)
    other = VOModel.from_config(replace(config.model, pose_net="one_layer"))
    with pytest.raises(ConfigError, match="config.model"):
        Stage1System(other, config)
    system = Stage1System(VOModel.from_config(config.model), config)
    assert dict(system.hparams) == {"config": config.to_dict()}
    optimizers = system.configure_optimizers()
    assert isinstance(optimizers["optimizer"], torch.optim.Adam)
    assert optimizers["optimizer"].param_groups[0]["lr"] == config.optim.lr
    frames = torch.zeros(1, 3, 3, 64, 64)
    with pytest.raises(ShapeError, match="missing 'K'"):
        split_batch({"frames": frames})
    with pytest.raises(ShapeError, match=r"batch\['frames_aug'\]"):
        split_batch({"frames": frames, "frames_aug": frames[:, :2], "K": torch.eye(3)[None]})
    _, inputs, K = split_batch({"frames": frames, "K": torch.eye(3, dtype=torch.float64)[None]})
    assert inputs is frames and K.dtype == torch.float32
    channels_last = torch.zeros(1, 3, 64, 64, 3).permute(0, 1, 4, 2, 3)  # HWC images permuted, as decoded
    frames, inputs, _ = split_batch({"frames": channels_last, "frames_aug": channels_last, "K": K})
    assert frames.is_contiguous() and inputs.is_contiguous() and torch.equal(frames, channels_last)


def test_ddp_on_two_cpu_processes_splits_the_data_and_keeps_weights_in_sync(two_rank_script, ddp_stage1_script):
    # "ddp" starts the script again for rank 1, so it runs as a script of its own, not inside pytest
    reports, out = two_rank_script(ddp_stage1_script)
    assert all(r["world_size"] == 2 and r["backend"] == "gloo" and r["global_step"] == 2 for r in reports)
    seen = [set(r["seen"]) for r in reports]
    assert not seen[0] & seen[1] and seen[0] | seen[1] == {0, 1, 2, 3}  # DistributedSampler split the snippets
    assert reports[0]["initial"] == reports[1]["initial"]  # the same seed on both ranks
    assert reports[0]["parameters"] == reports[1]["parameters"] != reports[0]["initial"]  # all-reduced steps
    assert load_checkpoint(out / "checkpoints" / "last.ckpt").stage == 1
