"""Test-time adaptation (ltmvo.training.adaptation, recipes.experiment.adapt) on real KITTI frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from envs.snippets import SnippetDataset
from envs.sources import Resized
from envs.sources.kitti import KittiOdometry
from ltmvo.agent import StreamingVO
from ltmvo.checkpoints import load_checkpoint, load_model
from ltmvo.config import ConfigError
from ltmvo.losses.objectives import full_objective
from ltmvo.shipped import shipped_checkpoint
from ltmvo.training.adaptation import AdaptationBudget, FinalRateDrop, adaptation_config
from recipes.experiment.adapt import adapt_to_source
from recipes.experiment.cli import TrainerOptions

FRAMES = 13  # two 7-frame snippets' worth of the shipped model's working size
QUIET = TrainerOptions(accelerator="cpu", quiet=True)


class _WithK(Resized):
    """The clip with another K (a mis-calibrated camera): the frames stay, the warps change."""

    def __init__(self, source, K):
        super().__init__(source, *source.image_size)
        self._other_K = np.asarray(K, dtype=np.float64)

    @property
    def K(self) -> np.ndarray:
        return self._other_K


@pytest.fixture(scope="module")
def clip(shared_data):
    """The first frames of the real KITTI 06 clip at the shipped model's working size (64 x 128)."""
    _, config = load_model(shipped_checkpoint())
    kitti = KittiOdometry(shared_data / "kitti_odometry", "06", camera=0)
    return Resized(kitti[:FRAMES], config.data.height, config.data.width)


def _photometric(model, config, source) -> float:
    """L_A of every snippet of ``source`` without augmentation (the networks in eval mode)."""
    model.eval()
    dataset = SnippetDataset([source], config.data.snippet_length)
    with torch.no_grad():
        values = []
        for index in range(len(dataset)):
            item = dataset[index]
            outputs = model(item["frames"][None])
            terms = full_objective(item["frames"][None], outputs.disps, outputs.poses, item["K"][None], config.loss)
            values.append(float(terms["appearance"]))
    return float(np.mean(values))


def _adapted(source, out, steps=8):
    model, config = load_model(shipped_checkpoint())
    path = adapt_to_source(
        model, config, source, out, AdaptationBudget(steps=steps, lr=5e-4), QUIET, adapted_from=shipped_checkpoint()
    )
    return model.eval(), config, path


def _trajectory(model, config, source) -> np.ndarray:
    agent = StreamingVO.from_model_and_config(model, config, device="cpu")
    images = torch.from_numpy(np.stack([source.image(i) for i in range(len(source))])).permute(0, 3, 1, 2)
    return agent.run(images.float() / 255.0)


def test_adaptation_lowers_the_photometric_loss_on_a_short_clip(clip, tmp_path):
    model, config = load_model(shipped_checkpoint())
    before = _photometric(model, config, clip)
    adapted, _, path = _adapted(clip, tmp_path, steps=12)
    after = _photometric(adapted, config, clip)
    assert after < 0.95 * before, (before, after)
    # the adapted checkpoint streams like any other, and records what it was adapted from
    saved = load_checkpoint(path)
    assert saved.stage == 1 and saved.extra["adaptation"]["steps"] == 12 and saved.extra["adaptation"]["lr"] == 5e-4
    assert saved.extra["adapted_from"] == str(shipped_checkpoint())
    assert (tmp_path / "adapted" / f"{clip.name}" / "checkpoints" / "last.ckpt").is_file()


def test_a_wrong_K_changes_the_adapted_result(clip, tmp_path):
    wrong = clip.K.copy()
    wrong[0, 0] *= 2.0  # twice the focal length: another field of view
    wrong[0, 2] += 20.0  # the principal point off by a sixth of the width
    runs = {
        "right": _adapted(clip, tmp_path / "right"),
        "again": _adapted(clip, tmp_path / "again"),
        "wrong": _adapted(_WithK(clip, wrong), tmp_path / "wrong"),
    }
    paths = {name: _trajectory(model, config, clip) for name, (model, config, _) in runs.items()}
    # adaptation is deterministic, so the difference is K's alone
    np.testing.assert_allclose(paths["right"], paths["again"], atol=1e-6)
    assert np.abs(paths["right"][:, :3, :] - paths["wrong"][:, :3, :]).max() > 1e-3


def test_a_clip_shorter_than_a_snippet_is_refused_naming_the_stride(clip, tmp_path):
    model, config = load_model(shipped_checkpoint())
    with pytest.raises(Exception, match="7-frame snippets.*has 4 frames.*--stride 3"):
        adapt_to_source(model, config, clip[:4], tmp_path, AdaptationBudget(steps=1), QUIET, adapted_from=tmp_path)


def test_the_budget_sets_a_constant_rate_and_epochs_from_the_passes_over_the_snippets():
    _, config = load_model(shipped_checkpoint())
    budget = AdaptationBudget(steps=600, lr=1e-4, steps_per_epoch=50, batch_size=1)
    # 30 batches a pass (KITTI 00's 200 frames, every third): 20 epochs of 30 steps
    adapted = adaptation_config(config, budget, batches=30)
    assert (adapted.optim.lr, adapted.optim.epochs, adapted.optim.steps_per_epoch) == (1e-4, 20, 30)
    assert adapted.optim.lr_drop_epoch is None and adapted.data.batch_size == 1
    assert adapted.loss == config.loss and adapted.model == config.model
    assert replace(adapted, optim=config.optim, data=config.data) == config
    assert adaptation_config(config, replace(budget, batch_size=None), 1000).data == config.data
    assert adaptation_config(config, budget, batches=1000).optim.epochs == 12


class _Trainer:
    def __init__(self, lr):
        self.optimizers = [torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=lr)]
        self.global_step = 0


@pytest.mark.parametrize(
    "budget, drops_at",
    [({"steps": 100}, 80), ({"steps": 100, "final_fraction": 0.5}, 50), ({"steps": 10, "final_fraction": 0.0}, None)],
)
def test_the_rate_drops_once_for_the_budgets_last_share(budget, drops_at):
    callback, trainer = FinalRateDrop(AdaptationBudget(**budget), 0.1), _Trainer(1e-3)
    rates = []
    for step in range(budget["steps"]):
        trainer.global_step = step
        callback.on_train_batch_start(trainer, None, None, step)
        rates.append(trainer.optimizers[0].param_groups[0]["lr"])
    expected = [1e-3 if drops_at is None or step < drops_at else 1e-4 for step in range(budget["steps"])]
    assert rates == pytest.approx(expected)
    # resumed after the drop: not again
    again = FinalRateDrop(AdaptationBudget(**budget), 0.1)
    again.load_state_dict(callback.state_dict())
    again.on_train_batch_start(trainer, None, None, 0)
    assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(expected[-1])


def test_a_budget_in_minutes_drops_the_rate_by_the_clock(monkeypatch):
    callback, trainer = FinalRateDrop(AdaptationBudget(steps=None, minutes=1.0), 0.1), _Trainer(1e-3)
    clock = iter([0.0, 30.0, 47.0, 49.0])
    monkeypatch.setattr("ltmvo.training.adaptation.time.monotonic", lambda: next(clock))
    callback.on_train_start(trainer, None)
    rates = []
    for _ in range(3):  # at 30 s and 47 s before the last fifth of the minute begins, at 49 s within it
        callback.on_train_batch_start(trainer, None, None, 0)
        rates.append(trainer.optimizers[0].param_groups[0]["lr"])
    assert rates == pytest.approx([1e-3, 1e-3, 1e-4])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"steps": None, "minutes": None}, "give steps, minutes or both"),
        ({"steps": 0}, "steps: expected an integer >= 1"),
        ({"steps": True}, "steps: expected an integer >= 1"),
        ({"minutes": -1.0}, "minutes: expected a positive number"),
        ({"lr": float("nan")}, "lr: expected a positive number"),
        ({"final_fraction": 1.0}, "final_fraction: expected a share in"),
        ({"batch_size": 0}, "batch_size: expected an integer >= 1"),
    ],
)
def test_a_bad_budget_is_named(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        AdaptationBudget(**kwargs)
