"""Properties of VOSequenceEnv over generated episodes and actions (hypothesis)."""

from __future__ import annotations

from functools import cache

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from envs import VOSequenceEnv
from envs.sources import SyntheticSource
from ltmvo.evaluation.trajectory import chain, rigid_inverse
from ltmvo.geometry import se3

N_FRAMES = 40


@cache
def _env() -> VOSequenceEnv:
    return VOSequenceEnv(SyntheticSource(seed=11, length=N_FRAMES, height=12, width=40))


@st.composite
def episodes(draw: st.DrawFn) -> tuple[int, int, list[np.ndarray]]:
    start = draw(st.integers(0, N_FRAMES - 2))
    length = draw(st.integers(2, min(N_FRAMES - start, 12)))
    action = arrays(np.float32, (6,), elements=st.floats(-3.0, 3.0, width=32))
    return start, length, draw(st.lists(action, min_size=length - 1, max_size=length - 1))


@given(episodes())
def test_any_episode_and_actions(episode: tuple[int, int, list[np.ndarray]]) -> None:
    start, length, actions = episode
    env = _env()
    obs, info = env.reset(options={"start": start, "length": length})
    assert env.observation_space.contains(obs) and info["index"] == start
    indices = [info["index"]]
    terminated = False
    for k, action in enumerate(actions):
        assert not terminated
        obs, reward, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs)
        assert truncated is False and type(terminated) is bool
        assert -2 * np.pi - 1e-6 <= reward <= 0.0
        indices.append(info["index"])
    assert terminated, "the episode must end with its last frame"
    assert indices == list(range(start, start + length))
    expected = chain(se3.from_vec(torch.from_numpy(np.stack(actions).astype(np.float64))).numpy())
    np.testing.assert_allclose(info["trajectory"], expected, atol=1e-9)
    np.testing.assert_allclose(info["trajectory"][0], np.eye(4))


@given(st.integers(0, N_FRAMES - 2), st.integers(2, N_FRAMES))
def test_true_relative_poses_chain_to_the_ground_truth(start: int, length: int) -> None:
    length = min(length, N_FRAMES - start)
    env = _env()
    gt = env.source.poses
    env.reset(options={"start": start, "length": length})
    rewards = []
    for t in range(start + 1, start + length):
        true = rigid_inverse(gt[t]) @ gt[t - 1]  # T_{t-1->t}
        action = se3.to_vec(torch.from_numpy(true)).numpy().astype(np.float32)
        _, reward, terminated, _, info = env.step(action)
        rewards.append(reward)
    assert terminated
    truth = np.linalg.inv(gt[start]) @ gt[start : start + length]
    np.testing.assert_allclose(info["gt_trajectory"], truth, atol=1e-12)
    np.testing.assert_allclose(info["trajectory"], truth, atol=1e-4)  # float32 actions
    assert min(rewards) > -1e-4
