"""VOSequenceEnv: the Gymnasium contract for every source kind, episodes, rewards, metrics, misuse."""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import envs
from envs import ENV_ID, VOSequenceEnv
from envs.sources import KittiOdometry, KittiRaw, Source, SyntheticSource, TumRgbd, VideoFile
from envs.sources.base import MAX_FOCAL_FRAMES, check_intrinsics
from ltmvo.errors import DataError
from ltmvo.evaluation.metrics import KITTI_LENGTHS
from ltmvo.evaluation.scoring import SCORE_KEYS
from ltmvo.geometry import se3
from ltmvo.geometry.se3_numpy import rigid_inverse
from tests.envs.sources.test_sources_kitti import write_raw
from tests.envs.sources.test_sources_tum import write_tum
from tests.envs.sources.test_sources_video import write_video


def _source(kind: str, tmp_path: Path, shared_data: Path) -> Source:
    if kind == "synthetic":
        return SyntheticSource(seed=1, length=12, height=24, width=72)
    if kind == "kitti_odometry":
        return KittiOdometry(shared_data / "kitti_odometry", "06", camera=0)[:6]
    if kind == "kitti_raw":
        return KittiRaw(write_raw(tmp_path)[0], "2011_09_26", 1)
    if kind == "tum":
        return TumRgbd(write_tum(tmp_path))
    return VideoFile(write_video(tmp_path / "clip.avi"), fov_deg=60.0)


def _true_action(env: VOSequenceEnv, index: int) -> np.ndarray:
    """The 6-vector of T_{index-1 -> index} from the source's ground truth."""
    gt = env.source.poses
    T = rigid_inverse(gt[index]) @ gt[index - 1]
    return se3.to_vec(torch.from_numpy(T)).numpy().astype(np.float32)


def _answer_truly(env: VOSequenceEnv, first: np.ndarray | None = None, noise: float = 0.0, seed: int = 0):
    """Play the episode after a reset answering each frame seen with its true T_{t-1->t} (+ noise).

    The first step answers I_0 with ``first`` (zeros by default), which the env ignores.
    Returns the per-step rewards and the last step's info.
    """
    rng = np.random.default_rng(seed)
    action = np.zeros(6, np.float32) if first is None else first
    rewards, terminated = [], False
    while not terminated:
        _, reward, terminated, _, info = env.step(action)
        rewards.append(reward)
        if not terminated:
            action = _true_action(env, info["index"]) + (noise * rng.standard_normal(6)).astype(np.float32)
    return rewards, info


@pytest.mark.parametrize("kind", ["synthetic", "kitti_odometry", "kitti_raw", "tum", "video"])
def test_check_env_passes_for_every_source_kind(kind: str, tmp_path: Path, shared_data: Path) -> None:
    env = gym.make(ENV_ID, source=_source(kind, tmp_path, shared_data), height=24, width=64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # The only remark allowed: poses are not a [-1, 1] box (the action is a physical motion).
    others = [str(w.message) for w in caught if "normalized space" not in str(w.message)]
    assert not others, others
    env.close()


def test_registered_and_makes_a_synthetic_env_by_default() -> None:
    assert ENV_ID in gym.registry and envs.VOSequenceEnv is VOSequenceEnv
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == (128, 416, 3) and isinstance(env.unwrapped.source, SyntheticSource)
    assert env.spec.id == ENV_ID and env.spec.max_episode_steps is None


def test_an_episode_plays_the_requested_frames() -> None:
    src = SyntheticSource(seed=2, length=30, height=24, width=72)
    env = VOSequenceEnv(src)
    obs, info = env.reset(options={"start": 5, "length": 4})
    assert info["index"] == 5 and info["step"] == 0 and info["timestamp"] == pytest.approx(0.5)
    np.testing.assert_array_equal(obs["image"], src.image(5))
    np.testing.assert_array_equal(obs["intrinsics"], src.K.astype(np.float32))
    np.testing.assert_array_equal(info["pose"], src.poses[5])
    seen, steps = [], []
    for step in range(4):  # N frames take N steps: the last answers I_{N-1} and returns it again
        obs, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))
        seen.append(info["index"])
        steps.append(info["step"])
        assert type(terminated) is bool and truncated is False and isinstance(reward, float)
        assert terminated == (step == 3) and ("trajectory" in info) == terminated
        np.testing.assert_array_equal(obs["image"], src.image(info["index"]))
        np.testing.assert_array_equal(info["pose"], src.poses[info["index"]])
        assert info["timestamp"] == pytest.approx(0.1 * info["index"])
    assert seen == [6, 7, 8, 8] and steps == [1, 2, 3, 4]
    assert info["trajectory"].shape == (4, 4, 4) and info["gt_trajectory"].shape == (4, 4, 4)
    np.testing.assert_allclose(info["gt_trajectory"], np.linalg.inv(src.poses[5]) @ src.poses[5:9], atol=1e-12)
    with pytest.raises(ResetNeeded, match="episode has ended"):
        env.step(np.zeros(6, np.float32))
    obs, info = env.reset()  # no options: the whole source
    assert info["index"] == 0 and env._length == 30


def test_rewards_measure_the_relative_pose_error() -> None:
    src = SyntheticSource(seed=2, length=30, height=24, width=72)
    env = VOSequenceEnv(src)
    env.reset(options={"start": 10, "length": 6})
    _, reward, *_ = env.step(np.array([0.5, 0, 0, 0, 0, 3.0], np.float32))  # answers I_0: ignored
    assert reward == 0.0
    _, reward, *_ = env.step(_true_action(env, 11))  # answers I_1 = frame 11
    assert -1e-5 < reward <= 0.0
    true = _true_action(env, 12)
    off = true.copy()
    off[1] += 0.05  # 0.05 rad of extra yaw
    _, reward, *_ = env.step(off)
    assert reward == pytest.approx(-0.05, abs=2e-3)
    scaled = _true_action(env, 13) * np.array([1, 1, 1, 7, 7, 7], np.float32)  # monocular: scale is free
    _, reward, *_ = env.step(scaled)
    assert -1e-4 < reward <= 0.0
    backwards = _true_action(env, 14) * np.array([1, 1, 1, -1, -1, -1], np.float32)
    _, reward, terminated, *_ = env.step(backwards)
    assert reward == pytest.approx(-np.pi, abs=1e-2) and not terminated
    _, reward, terminated, *_ = env.step(_true_action(env, 14))  # answers frame 15: T_{14->15} is due
    assert reward < -1e-3 and terminated
    env.reset(options={"start": 10, "length": 6})
    rewards, _ = _answer_truly(env)
    assert rewards[0] == 0.0 and len(rewards) == 6 and all(-1e-4 < r <= 0.0 for r in rewards)


def test_final_info_has_the_trajectory_and_its_metrics() -> None:
    src = SyntheticSource(seed=0, length=170, height=16, width=48)
    assert src.path_length > 110.0
    env = VOSequenceEnv(src)
    for noise in (0.0, 0.01):
        env.reset(options={"start": 0})
        _, info = _answer_truly(env, noise=noise)
        assert info["trajectory"].shape == (170, 4, 4)
        metrics = info["metrics"]
        assert tuple(metrics) == SCORE_KEYS and metrics["lengths_m"] == list(KITTI_LENGTHS)  # a path over 100 m
        if noise == 0.0:
            np.testing.assert_allclose(info["trajectory"], info["gt_trajectory"], atol=1e-3)
            assert metrics["ate_m"] < 1e-3 and metrics["t_rel_percent"] < 1e-2 and metrics["r_rel_deg_per_m"] < 1e-3
        else:
            assert metrics["ate_m"] > 0.05 and metrics["t_rel_percent"] > 0.5 and metrics["r_rel_deg_per_m"] > 0.01


def test_metrics_that_are_undefined_are_nan() -> None:
    env = VOSequenceEnv(SyntheticSource(seed=0, length=20, height=16, width=48))
    env.reset()
    _, info = _answer_truly(env)
    assert info["metrics"]["ate_m"] < 1e-3
    # 15 m of path: no 100 m segment, so the relative errors run over 10..80 % of the path
    path = info["metrics"]["path_length_m"]
    assert 10 < path < 20 and info["metrics"]["lengths_m"] == [round(path * k / 10, 3) for k in range(1, 9)]
    assert info["metrics"]["num_segments"] > 0 and info["metrics"]["t_rel_percent"] < 1e-2
    env.reset()
    for _ in range(20):
        _, _, terminated, _, info = env.step(np.zeros(6, np.float32))
    assert terminated and np.isnan(info["metrics"]["ate_m"])  # an estimate that never moves cannot be aligned
    assert np.isnan(info["metrics"]["t_rel_percent"]) and info["metrics"]["num_segments"] == 0


def test_without_ground_truth_the_reward_is_zero(tmp_path: Path) -> None:
    env = VOSequenceEnv(VideoFile(write_video(tmp_path / "v.avi"), fov_deg=60.0))
    _, info = env.reset()
    assert "pose" not in info
    rewards = []
    terminated = False
    while not terminated:
        _, reward, terminated, _, info = env.step(np.full(6, 0.01, np.float32))
        rewards.append(reward)
    assert rewards == [0.0] * 12 and "metrics" not in info and info["trajectory"].shape == (12, 4, 4)


def test_misuse_is_a_clear_error() -> None:
    env = VOSequenceEnv(SyntheticSource(seed=0, length=10, height=16, width=48))
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(np.zeros(6, np.float32))
    env.reset()
    # the first step's action is ignored, but it is checked like any other
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.zeros(5, np.float32))
    with pytest.raises(TypeError, match="float32, got float64"):
        env.step(np.zeros(6))
    with pytest.raises(TypeError, match="float32, got int64"):
        env.step(np.zeros(6, np.int64))
    with pytest.raises(TypeError, match="float32 array"):
        env.step("forward")
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0], np.float32))
    with pytest.raises(ValueError, match="outside the action space"):
        env.step(np.array([4.0, 0, 0, 0, 0, 0], np.float32))
    env.step([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # a list of numbers is fine
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"begin": 1})
    with pytest.raises(ValueError, match=r"options\['start'\]"):
        env.reset(options={"start": 9})
    with pytest.raises(ValueError, match=r"options\['length'\]"):
        env.reset(options={"start": 3, "length": 8})
    with pytest.raises(ValueError, match=r"options\['length'\]"):
        env.reset(options={"length": 1})
    with pytest.raises(TypeError, match="integer"):
        env.reset(options={"start": 1.5})


def test_the_first_action_is_ignored() -> None:
    """I_0 has no predecessor: whatever answers it, the rewards and the trajectory are the same."""
    env = VOSequenceEnv(SyntheticSource(seed=3, length=12, height=16, width=48))
    runs = []
    for first in (np.zeros(6, np.float32), np.array([1.0, -2.0, 0.5, 40.0, -7.0, 99.0], np.float32)):
        env.reset(options={"start": 2, "length": 7})
        runs.append(_answer_truly(env, first=first))
    (rewards_a, info_a), (rewards_b, info_b) = runs
    assert rewards_a == rewards_b and rewards_a[0] == 0.0 and len(rewards_a) == 7
    np.testing.assert_array_equal(info_a["trajectory"], info_b["trajectory"])
    np.testing.assert_allclose(info_a["trajectory"], info_a["gt_trajectory"], atol=1e-4)
    # while a wrong answer to a later frame does change them
    env.reset(options={"start": 2, "length": 7})
    env.step(np.zeros(6, np.float32))
    _, reward, *_ = env.step(np.array([0, 0, 0, 0, 0, 1], np.float32))  # driving backwards
    assert reward < -2.0


def test_random_starts_follow_the_seed() -> None:
    env = VOSequenceEnv(SyntheticSource(seed=0, length=50, height=16, width=48), episode_length=5, random_start=True)
    starts = [env.reset(seed=s)[1]["index"] for s in (1, 1, 2, 3, 4, 5)]
    assert starts[0] == starts[1] and len(set(starts)) > 2
    assert all(0 <= s <= 45 for s in starts)


def test_render_shows_the_frame_beside_the_paths() -> None:
    src = SyntheticSource(seed=0, length=10, height=32, width=104)
    env = VOSequenceEnv(src, render_mode="rgb_array")
    obs, _ = env.reset()
    obs, *_ = env.step(np.zeros(6, np.float32))
    for t in range(1, 4):
        obs, *_ = env.step(_true_action(env, t))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (160, 104 + 160, 3)
    np.testing.assert_array_equal(frame[:32, :104], obs["image"])
    panel = frame[:, 104:].astype(int)
    assert (np.abs(panel - 245).sum(-1) > 100).sum() > 10  # the paths are drawn
    quiet = VOSequenceEnv(src)
    quiet.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_batches_and_autoresets(mode: str) -> None:
    src = SyntheticSource(seed=0, length=20, height=16, width=48)
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, source=src, episode_length=3, random_start=True)
    obs, info = vec.reset(seed=4)
    assert obs["image"].shape == (2, 16, 48, 3) and obs["intrinsics"].shape == (2, 3, 3)
    zeros = np.zeros((2, 6), np.float32)
    for _ in range(2):
        obs, rewards, terminated, truncated, info = vec.step(zeros)
        assert not terminated.any()
    obs, rewards, terminated, truncated, info = vec.step(zeros)  # 3 frames, 3 steps
    assert rewards.shape == (2,) and terminated.all() and not truncated.any()
    obs, rewards, terminated, truncated, info = vec.step(zeros)  # the step after the end resets
    assert not terminated.any() and (info["step"] == 0).all()
    vec.close()


def _table(doc: str, heading: str) -> list[list[str]]:
    section = doc.split(f"## {heading}")[1].split("##")[0]
    rows = [line.strip().strip("|").split("|") for line in section.splitlines() if line.strip().startswith("|")]
    return [[cell.strip() for cell in row] for row in rows[2:]]


def test_the_docstring_tables_describe_the_spaces() -> None:
    env = VOSequenceEnv(SyntheticSource(seed=0, length=5, height=16, width=48), max_translation=100.0)
    doc = VOSequenceEnv.__doc__
    for key, _, shape, dtype, low, high in _table(doc, "Observation Space"):
        space = env.observation_space[key.strip('"')]
        expected_shape = tuple(int(s) if s.isdigit() else {"H": 16, "W": 48}[s] for s in re.findall(r"\w+", shape))
        assert space.shape == expected_shape and space.dtype == np.dtype(dtype)
        assert float(space.low.min()) == float(low) and float(space.high.max()) == float(high)
    rows = _table(doc, "Action Space")
    assert [r[0] for r in rows] == ["0-2", "3-5"]
    np.testing.assert_allclose(env.action_space.high, [np.pi] * 3 + [100.0] * 3, rtol=1e-6)
    np.testing.assert_allclose(env.action_space.low, -env.action_space.high)
    assert env.action_space.shape == (6,) and env.action_space.dtype == np.float32
    for heading in ("Description", "Rewards", "Starting State", "Episode End", "Arguments", "Version History"):
        assert f"## {heading}" in doc


@pytest.mark.parametrize("factory", [lambda: VOSequenceEnv(SyntheticSource(seed=0, length=1, height=16, width=16))])
def test_a_source_needs_two_frames(factory: Callable[[], VOSequenceEnv]) -> None:
    with pytest.raises(Exception, match="at least 2 frames"):
        factory()


class _Camera(Source):
    """Flat grey 24x64 frames seen through the intrinsics ``K`` (checked as a video's are)."""

    def __init__(self, K: np.ndarray) -> None:
        super().__init__(name="camera", K=K, timestamps=np.arange(4) * 0.1, poses=None, image_size=(24, 64))
        check_intrinsics(self.name, self.K, self.image_size)

    def _read_image(self, index: int) -> np.ndarray:
        return np.full((24, 64, 3), 40 * index, dtype=np.uint8)


def test_intrinsics_no_camera_has_are_refused_and_the_largest_accepted_pass_check_env() -> None:
    for K, says in (
        (np.diag([1e30, 1e30, 1.0]), "exceed 100 times the 64x24 frame"),
        ([[50.0, 1e9, 32.0], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]], "skew 1e\\+09"),
        ([[50.0, 0.0, 1e30], [0.0, 50.0, 1e30], [0.0, 0.0, 1.0]], r"principal point \(1e\+30, 1e\+30\)"),
        ([[50.0, 0.0, -65.0], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]], "lies more than a frame's size outside"),
    ):
        with pytest.raises(DataError, match=f"camera: .*{says}"):
            _Camera(np.array(K))
    largest = MAX_FOCAL_FRAMES * 64
    for height, width in ((24, 64), (240, 640)):  # also enlarged tenfold by the env
        env = VOSequenceEnv(_Camera(np.array([[largest, 0, 127.5], [0, largest, 47.5], [0, 0, 1]])), height, width)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env)
        assert env.observation_space["intrinsics"].contains(env.reset()[0]["intrinsics"])
        env.close()
