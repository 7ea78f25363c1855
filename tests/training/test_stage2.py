"""ltmvo.training.stage2: the second layer on cached windows, the memory-saving backward, training."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from envs.sources.synthetic import SyntheticSource
from ltmvo.checkpoints import load_checkpoint, load_model, save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.geometry import se3
from ltmvo.losses.objectives import long_term_objective
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.feature_cache import CacheError, CacheSequence, FeatureCache, extract
from ltmvo.training.stage2 import (
    CacheDataModule,
    Stage2System,
    long_term_loss,
    second_layer_poses,
    train_stage2,
)
from ltmvo.training.trainer import build_trainer

FRAMES = 25
N = 7
SECOND = "pose_net.second."


@pytest.fixture(scope="module")
def config():
    return experiment_preset("two_stage", "smoke")  # M = 2 snippets: 13-frame windows


@pytest.fixture(scope="module")
def model(config) -> VOModel:
    torch.manual_seed(0)
    return VOModel.from_config(config.model).eval()


@pytest.fixture(scope="module")
def frames() -> tuple[list[np.ndarray], np.ndarray]:
    src = SyntheticSource(seed=4, length=FRAMES, height=64, width=128)
    return [src[i].image for i in range(FRAMES)], src.K


@pytest.fixture(scope="module")
def cache_root(model, frames, tmp_path_factory):
    images, K = frames
    root = tmp_path_factory.mktemp("cache")
    extract(model, [CacheSequence("seq", images, K)], root, chunk_size=12)
    return root


def _batch(cache_root, starts, length):
    cache = FeatureCache(cache_root)
    items = [cache.load_window("seq", s, length).as_dict() for s in starts]
    return {k: torch.stack([item[k] for item in items]) for k in items[0]}


@pytest.mark.parametrize("start", [0, 6])
def test_second_layer_on_cached_inputs_equals_streaming_with_reanchoring(model, frames, cache_root, start):
    """The cache + second_layer_poses reproduce RecurrentPoseNet.step, re-anchored every N-1 frames,
    with the first layer carried from frame 0 and the second layer fresh at the window start."""
    _check_cached_equals_streaming(model, frames, cache_root, start)


def test_a_residual_second_layer_on_cached_inputs_equals_streaming(config, frames, tmp_path):
    torch.manual_seed(1)
    residual = VOModel.from_config(replace(config.model, second_layer_residual=True)).eval()
    images, K = frames
    extract(residual, [CacheSequence("seq", images, K)], tmp_path, chunk_size=12)
    assert FeatureCache(tmp_path).load_window("seq", 6, N).first_rel_vec.shape == (N, 6)
    _check_cached_equals_streaming(residual, frames, tmp_path, 6)


def _check_cached_equals_streaming(model, frames, cache_root, start):
    images, _ = frames
    length = 3 * (N - 1) + 1
    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
    pose_net = model.pose_net
    with torch.no_grad():
        depth = model.depth_net(x)[1][-1]
        state = pose_net.init_state(x[:1], depth[:1])
        streamed = []
        for t in range(1, start + length):
            if t - 1 == start:
                state = replace(state, second=pose_net.second.init_state())
            out, state = pose_net.step(x[t : t + 1], state, depth[t : t + 1])
            if t > start:
                streamed.append(out["abs_vec"])
            if t % (N - 1) == 0:
                state = pose_net.reanchor(state)
        cached = second_layer_poses(pose_net.second, _batch(cache_root, [start], length), N)
    assert cached.shape == (1, 3, N - 1, 6)
    torch.testing.assert_close(cached.reshape(-1, 6), torch.cat(streamed), atol=1e-6, rtol=1e-4)


def _grads(second, fn):
    second.zero_grad()
    value = fn()
    out = {name: p.grad.clone() for name, p in second.named_parameters()}
    second.zero_grad()
    return value, out


@pytest.mark.parametrize(
    ("truncate_every", "automask"),
    # the default run covers each value of each setting; the other two pairs run with -m slow
    [
        (None, True),
        (1, False),
        pytest.param(None, False, marks=pytest.mark.slow),
        pytest.param(1, True, marks=pytest.mark.slow),
    ],
)
def test_memory_saving_backward_equals_the_full_graph(model, config, cache_root, truncate_every, automask):
    weights = replace(config.loss, automask=automask)
    batch = _batch(cache_root, [0, 6], 2 * (N - 1) + 1)  # two chained snippets
    images = batch["images"].float() / 255.0
    second = model.pose_net.second

    def efficient():
        vecs = second_layer_poses(second, batch, N, truncate_every=truncate_every)
        torch.manual_seed(7)  # the auto-mask's tie-breaking noise
        loss, grads = long_term_loss(vecs.detach(), images, batch["anchor_disps"], batch["K"], weights)
        vecs.backward(grads)
        return loss

    def plain():
        vecs = second_layer_poses(second, batch, N, truncate_every=truncate_every)
        torch.manual_seed(7)
        loss = long_term_objective(images, batch["anchor_disps"], se3.from_vec(vecs), batch["K"], weights)
        loss.backward()
        return loss.detach()

    loss_a, grads_a = _grads(second, efficient)
    loss_b, grads_b = _grads(second, plain)
    torch.testing.assert_close(loss_a, loss_b, atol=1e-6, rtol=1e-5)
    assert all(g.abs().sum() > 0 for g in grads_b.values())
    for name in grads_b:
        torch.testing.assert_close(grads_a[name], grads_b[name], atol=1e-5, rtol=1e-4, msg=name)


def test_truncated_bptt_cuts_the_chain_between_snippets(model, cache_root):
    second = model.pose_net.second
    batch = _batch(cache_root, [0], 3 * (N - 1) + 1)

    def later_poses_wrt_first_snippet(truncate_every):
        hidden = batch["first_hidden"].clone().requires_grad_(True)
        vecs = second_layer_poses(second, {**batch, "first_hidden": hidden}, N, truncate_every=truncate_every)
        (grad,) = torch.autograd.grad(vecs[:, 1:].sum(), hidden)
        return grad[:, 1:N]  # H_1..H_6, the first snippet's inputs

    assert later_poses_wrt_first_snippet(None).abs().sum() > 0
    assert torch.equal(later_poses_wrt_first_snippet(1), torch.zeros_like(batch["first_hidden"][:, 1:N]))
    # every second snippet: snippet 1 still sees snippet 0, snippet 2 does not
    hidden = batch["first_hidden"].clone().requires_grad_(True)
    vecs = second_layer_poses(second, {**batch, "first_hidden": hidden}, N, truncate_every=2)
    assert torch.autograd.grad(vecs[:, 1].sum(), hidden, retain_graph=True)[0][:, 1:N].abs().sum() > 0
    assert torch.autograd.grad(vecs[:, 2].sum(), hidden)[0][:, 1 : 2 * N - 1].abs().sum() == 0


def test_stage2_trains_only_the_second_layer(model, config, cache_root, tmp_path):
    trained = VOModel.from_config(config.model)
    trained.load_state_dict(model.state_dict())
    before = {k: v.clone() for k, v in trained.state_dict().items()}
    system = Stage2System(trained, config)
    assert {n for n, p in system.named_parameters() if p.requires_grad} == {
        f"model.{n}" for n, _ in trained.named_parameters() if n.startswith(SECOND)
    }
    data = CacheDataModule(cache_root, cache_root, snippets=config.stage2.snippets, batch_size=1)
    trainer = build_trainer(config, tmp_path, max_epochs=1, quiet=True, logger=False)
    trainer.fit(system, datamodule=data)
    assert trainer.global_step == 3  # three 13-frame windows in 25 frames, batch 1
    assert not trained.depth_net.training and not trained.pose_net.first.training
    after = trained.state_dict()
    frozen = [k for k in before if not k.startswith(SECOND)]
    assert any("running_mean" in k for k in frozen)  # BatchNorm statistics are among them
    for key in frozen:
        assert torch.equal(before[key], after[key]), key
    changed = [k for k in before if k.startswith(SECOND) and not torch.equal(before[k], after[k])]
    assert changed == [k for k in before if k.startswith(SECOND)]
    assert np.isfinite(trainer.callback_metrics["val/long"].item())
    loaded = load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")
    assert loaded.stage == 2
    assert all(torch.equal(loaded.state_dict[k], after[k]) for k in after)


def test_train_stage2_from_a_checkpoint_resumes_and_refuses_a_foreign_cache(model, config, cache_root, tmp_path):
    stage1 = save_checkpoint(tmp_path / "stage1.pt", model, config, stage=1)
    quiet = {"quiet": True, "logger": False}
    whole_epochs = {**quiet, "steps_per_epoch": None}  # every window each epoch: 3 steps
    whole = train_stage2(stage1, cache_root, tmp_path / "whole", max_epochs=2, **whole_epochs)
    loaded = load_checkpoint(whole)
    assert loaded.stage == 2 and loaded.extra["stage1_state_dict_hash"]
    result, _ = load_model(whole)
    original = model.state_dict()
    for key, value in result.state_dict().items():
        assert torch.equal(value, original[key]) != key.startswith(SECOND), key
    # interrupted after one epoch, then resumed from last.ckpt: the same weights, bit for bit
    train_stage2(stage1, cache_root, tmp_path / "resumed", max_epochs=1, **whole_epochs)
    resumed, _ = load_model(train_stage2(stage1, cache_root, tmp_path / "resumed", max_epochs=2, **whole_epochs))
    assert load_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.ckpt").extra["global_step"] == 6
    for key, value in result.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key

    other = VOModel.from_config(config.model)  # other weights: not the cache's checkpoint
    foreign = save_checkpoint(tmp_path / "other.pt", other, config, stage=1)
    with pytest.raises(CacheError, match="frozen_hash"):
        train_stage2(foreign, cache_root, tmp_path / "run2", max_steps=1, **quiet)
    data = CacheDataModule(cache_root, snippets=config.stage2.snippets, batch_size=1)
    trainer = build_trainer(config, tmp_path / "run4", max_steps=1, **quiet)
    untouched = {k: v.clone() for k, v in other.state_dict().items()}
    with pytest.raises(CacheError, match="frozen_hash"):  # also when the system is fitted directly
        trainer.fit(Stage2System(other, config), datamodule=data)
    assert trainer.global_step == 0 and all(torch.equal(v, other.state_dict()[k]) for k, v in untouched.items())
    longer = replace(config, data=replace(config.data, snippet_length=5))
    with pytest.raises(CacheError, match="snippet_length"):
        train_stage2(stage1, cache_root, tmp_path / "run3", config=longer, max_steps=1, **quiet)
