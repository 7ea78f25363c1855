"""evaluate_agent (the agent stepped through VOSequenceEnv) and the StreamingValidation callback."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import pytorch_lightning as pl
import torch

from envs.evaluate import evaluate_agent, trajectory_metrics
from envs.sources.synthetic import SyntheticSource
from envs.validation import StreamingValidation
from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.evaluation.metrics import KITTI_LENGTHS
from ltmvo.evaluation.trajectory import chain
from ltmvo.geometry import se3
from ltmvo.geometry.se3_numpy import rigid_inverse
from ltmvo.nn.vo_model import VOModel

LENGTHS = (2.0, 4.0)  # metres: the 12-frame clips cover 6-10 m, shorter than any KITTI length


@pytest.fixture(scope="module")
def source() -> SyntheticSource:
    return SyntheticSource(seed=0, length=12, height=64, width=96)


@pytest.fixture(scope="module")
def model() -> VOModel:
    torch.manual_seed(0)
    return VOModel.from_config(experiment_preset("two_layer", "smoke").model)


class Recording:
    """Wraps an agent and keeps the actions it returned."""

    def __init__(self, agent: StreamingVO) -> None:
        self.agent, self.actions = agent, []

    def reset(self, observation):
        self.actions = []
        self.agent.reset(observation)

    def act(self, observation):
        action = self.agent.act(observation)
        self.actions.append(action)
        return action


class Oracle:
    """Answers the true T_{t-1->t} of the frames it has been shown (counting them)."""

    def __init__(self, poses: np.ndarray) -> None:
        self.poses, self.t = poses, 0

    def reset(self, observation):
        self.t = 0

    def act(self, observation):
        self.t += 1
        T = rigid_inverse(self.poses[self.t]) @ self.poses[self.t - 1]
        return se3.to_vec(torch.from_numpy(T)).numpy().astype(np.float32)


def test_evaluate_agent_trajectory_is_the_chained_actions(source, model):
    agent = Recording(StreamingVO(model, snippet_length=7, image_size=(64, 64)))
    trajectory, gt, metrics = evaluate_agent(agent, source, lengths=LENGTHS)
    assert trajectory.shape == (12, 4, 4) and gt.shape == (12, 4, 4) and len(agent.actions) == 11
    chained = chain(se3.from_vec(torch.from_numpy(np.stack(agent.actions)).double()).numpy())
    np.testing.assert_allclose(trajectory, chained, atol=1e-12, rtol=0)
    # the agent saw frame t when it answered T_{t-1->t}: the same as streaming the source's frames directly
    direct = StreamingVO(model, snippet_length=7, image_size=(64, 64)).run(source)
    np.testing.assert_allclose(trajectory, chain(direct), atol=1e-5, rtol=0)
    poses = source.poses
    np.testing.assert_allclose(gt, rigid_inverse(poses[0]) @ poses, atol=1e-12)
    assert math.isfinite(metrics["ate_m"]) and metrics["ate_m"] > 0
    assert metrics["num_segments"] > 0 and math.isfinite(metrics["t_rel_percent"])
    assert metrics["mean_reward"] < 0


def test_evaluate_agent_scores_the_truth_as_perfect(source):
    trajectory, gt, metrics = evaluate_agent(Oracle(source.poses[2:]), source, start=2, length=8, lengths=LENGTHS)
    assert trajectory.shape == (8, 4, 4)
    np.testing.assert_allclose(trajectory, gt, atol=1e-5)
    assert metrics["ate_m"] < 1e-4 and metrics["t_rel_percent"] < 1e-2 and metrics["r_rel_deg_per_m"] < 1e-2
    assert metrics["mean_reward"] > -1e-3
    # with the KITTI lengths a 6 m path has no segment: NaN, not an error
    _, _, kitti = evaluate_agent(Oracle(source.poses[2:]), source, start=2, length=8, lengths=KITTI_LENGTHS)
    assert kitti["num_segments"] == 0 and math.isnan(kitti["t_rel_percent"]) and kitti["ate_m"] < 1e-4


def test_trajectory_metrics_of_a_still_estimate_are_nan_not_an_error(source):
    gt = source.poses
    metrics = trajectory_metrics(gt, np.broadcast_to(np.eye(4), gt.shape), lengths=LENGTHS)
    assert math.isnan(metrics["ate_m"]) and math.isnan(metrics["t_rel_percent"])
    assert metrics["path_length_m"] > 5


class System(pl.LightningModule):
    """A minimal training system around a VOModel; the depth net frozen in eval mode (as stage 2)."""

    def __init__(self, model: VOModel) -> None:
        super().__init__()
        self.model = model.train()
        self.modes: list[tuple[int, bool, bool]] = []

    def on_fit_start(self) -> None:
        self.model.depth_net.requires_grad_(False).eval()

    def training_step(self, batch, batch_idx):
        self.modes.append((self.current_epoch, self.model.pose_net.training, self.model.depth_net.training))
        out = self.model(batch)
        return out.poses["rel_vec"].square().mean() + out.poses["abs_vec"].square().mean()

    def validation_step(self, batch, batch_idx):
        pass

    def configure_optimizers(self):
        return torch.optim.SGD([p for p in self.model.parameters() if p.requires_grad], lr=1e-3)


class Counting(StreamingValidation):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.runs = 0

    def run_sequences(self, pl_module, **kwargs):
        self.runs += 1
        return super().run_sequences(pl_module, **kwargs)


def _trainer(epochs: int, **kwargs) -> pl.Trainer:
    return pl.Trainer(
        accelerator="cpu",
        max_epochs=epochs,
        limit_train_batches=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        **kwargs,
    )


def _loader() -> torch.utils.data.DataLoader:
    frames = torch.rand(1, 3, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(frames), collate_fn=lambda b: b[0][0][None])


def test_callback_logs_finite_metrics_and_restores_modes(model):
    sources = [SyntheticSource(seed=s, length=10, height=64, width=64) for s in (0, 3)]
    callback = Counting(sources, on="train", image_size=(64, 64), lengths=LENGTHS)
    system = System(model)
    trainer = _trainer(2, callbacks=[callback])
    trainer.fit(system, train_dataloaders=_loader())
    assert callback.runs == 2
    metrics = trainer.callback_metrics
    names = [s.name for s in sources]
    for key in ("ate_m", "t_rel_percent", "r_rel_deg_per_m"):
        per_sequence = [float(metrics[f"val/{key}/{name}"]) for name in names]
        assert all(math.isfinite(v) for v in per_sequence)
        assert float(metrics[f"val/{key}"]) == pytest.approx(np.mean(per_sequence))
    assert set(callback.results) == set(names)
    # epoch 1 trained after an evaluation: the pose net back in train mode, the frozen depth net still eval
    assert system.modes == [(0, True, False), (1, True, False)]


def test_callback_every_n_epochs_skips_the_sanity_check_and_reads_the_config(model):
    base = experiment_preset("two_layer", "smoke")
    config = dataclasses.replace(base, data=dataclasses.replace(base.data, snippet_length=4))
    system = System(model)
    system.save_hyperparameters({"config": config.to_dict()})
    src = SyntheticSource(seed=1, length=10, height=96, width=96)
    callback = Counting([src], every_n_epochs=2, lengths=LENGTHS)
    trainer = _trainer(2, callbacks=[callback], limit_val_batches=1, num_sanity_val_steps=1)
    trainer.fit(system, train_dataloaders=_loader(), val_dataloaders=_loader())
    assert callback.runs == 1  # after epoch 1 only: not after the sanity check, not after epoch 0
    # the agent took N = 4 and 64 x 64 from the module's config (the source is 96 x 96)
    expected = evaluate_agent(StreamingVO(model, snippet_length=4, image_size=(64, 64)), src, lengths=LENGTHS)[2]
    other = evaluate_agent(StreamingVO(model, snippet_length=7), src, lengths=LENGTHS)[2]
    assert callback.results[src.name]["ate_m"] == pytest.approx(expected["ate_m"], rel=1e-6)
    assert callback.results[src.name]["ate_m"] != pytest.approx(other["ate_m"], rel=1e-6)
    assert float(trainer.callback_metrics["val/ate_m"]) == pytest.approx(expected["ate_m"], rel=1e-6)


def test_only_finite_values_are_logged():
    callback = StreamingValidation([SyntheticSource(seed=0, length=5, height=64, width=64)], prefix="v")
    nan = float("nan")
    logged = callback.summarise(
        {
            "a": {"ate_m": 1.0, "t_rel_percent": nan, "r_rel_deg_per_m": nan},
            "b": {"ate_m": 3.0, "t_rel_percent": 2.0, "r_rel_deg_per_m": nan},
        }
    )
    assert logged == {
        "v/ate_m/a": 1.0,
        "v/ate_m/b": 3.0,
        "v/ate_m": 2.0,
        "v/t_rel_percent/b": 2.0,
        "v/t_rel_percent": 2.0,
    }


def test_callback_refuses_bad_setup(model):
    src = SyntheticSource(seed=0, length=5, height=64, width=64)
    with pytest.raises(ValueError, match="names must differ"):
        StreamingValidation([src, SyntheticSource(seed=0, length=6, height=64, width=64)])
    with pytest.raises(TypeError, match="sources"):
        StreamingValidation([src.poses])
    with pytest.raises(ValueError, match="every_n_epochs"):
        StreamingValidation([src], every_n_epochs=0)
    with pytest.raises(ValueError, match="on"):
        StreamingValidation([src], on="test")
    with pytest.raises(ValueError, match="at least one"):
        StreamingValidation([])
    with pytest.raises(TypeError, match="VOModel"):
        StreamingValidation([src]).run_sequences(pl.LightningModule())
