"""Properties of VOSequenceEnv over generated episodes and actions (hypothesis)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
import torch
from gymnasium.error import ResetNeeded
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from envs import VOSequenceEnv
from envs.sources import SyntheticSource
from ltmvo.evaluation.trajectory import chain
from ltmvo.geometry import se3
from ltmvo.geometry.se3_numpy import rigid_inverse

N_FRAMES = 40
FLOATS = st.floats(-3.0, 3.0, width=32)  # inside the action space (|r| <= pi)


@cache
def _env() -> VOSequenceEnv:
    return VOSequenceEnv(SyntheticSource(seed=11, length=N_FRAMES, height=12, width=40))


def _vec(T: np.ndarray) -> np.ndarray:
    return se3.to_vec(torch.from_numpy(T)).numpy().astype(np.float32)


@st.composite
def episodes(draw: st.DrawFn) -> tuple[int, int, list[np.ndarray]]:
    """(start, length N, N actions): the k-th step answers the (k-1)-th frame of the episode."""
    start = draw(st.integers(0, N_FRAMES - 2))
    length = draw(st.integers(2, min(N_FRAMES - start, 12)))
    action = arrays(np.float32, (6,), elements=FLOATS)
    return start, length, draw(st.lists(action, min_size=length, max_size=length))


@given(episodes())
def test_any_episode_and_actions(episode: tuple[int, int, list[np.ndarray]]) -> None:
    start, length, actions = episode
    env = _env()
    obs, info = env.reset(options={"start": start, "length": length})
    assert env.observation_space.contains(obs) and info["index"] == start
    indices, rewards = [info["index"]], []
    terminated = False
    for action in actions:
        assert not terminated, "an episode of N frames takes N steps"
        obs, reward, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs)
        assert truncated is False and type(terminated) is bool
        assert -2 * np.pi - 1e-6 <= reward <= 0.0
        np.testing.assert_array_equal(obs["image"], env.source.image(info["index"]))
        indices.append(info["index"])
        rewards.append(reward)
    assert terminated, "the episode must end with the answer to its last frame"
    assert indices == [*range(start, start + length), start + length - 1]
    assert rewards[0] == 0.0  # the answer to I_0 is ignored
    # the first action answers I_0 and is ignored; the others are chained
    expected = chain(se3.from_vec(torch.from_numpy(np.stack(actions[1:]).astype(np.float64))).numpy())
    assert info["trajectory"].shape == (length, 4, 4)
    np.testing.assert_allclose(info["trajectory"], expected, atol=1e-9)
    np.testing.assert_allclose(info["trajectory"][0], np.eye(4))
    with pytest.raises(ResetNeeded, match="episode has ended"):
        env.step(actions[-1])


@given(st.integers(0, N_FRAMES - 2), st.integers(2, N_FRAMES), arrays(np.float32, (6,), elements=FLOATS))
def test_true_relative_poses_chain_to_the_ground_truth(start: int, length: int, first: np.ndarray) -> None:
    length = min(length, N_FRAMES - start)
    env = _env()
    gt = env.source.poses
    env.reset(options={"start": start, "length": length})
    # step k (1-based) answers frame start + k - 1 with T_{k-2 -> k-1}; step 1 with anything
    actions = [first] + [_vec(rigid_inverse(gt[t]) @ gt[t - 1]) for t in range(start + 1, start + length)]
    rewards = []
    for action in actions:
        _, reward, terminated, _, info = env.step(action)
        rewards.append(reward)
    assert terminated and len(rewards) == length
    truth = np.linalg.inv(gt[start]) @ gt[start : start + length]
    np.testing.assert_allclose(info["gt_trajectory"], truth, atol=1e-12)
    np.testing.assert_allclose(info["trajectory"], truth, atol=1e-4)  # float32 actions
    assert rewards[0] == 0.0 and min(rewards) > -1e-4
