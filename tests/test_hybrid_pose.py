"""ltmvo.hybrid_pose: the essential matrix of a flow field, scaled by depth; the hybrid agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.sources import Strided
from envs.sources.synthetic import SyntheticSource
from envs.vo_sequence import VOSequenceEnv
from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.geometry import se3_numpy
from ltmvo.hybrid_pose import HybridVO, pose_from_flow
from ltmvo.nn.flownet_decoder import FlowNetS
from ltmvo.nn.vo_model import VOModel

H, W = 64, 128


def _true_flow(depth: np.ndarray, K: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """``[H, W, 2]``: where each pixel of frame t-1 (at ``depth``) lands after ``motion`` = T_{t-1->t}."""
    v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T
    X = rays * depth[..., None] @ motion[:3, :3].T + motion[:3, 3]
    projected = X @ K.T
    return np.stack([projected[..., 0] / projected[..., 2] - u, projected[..., 1] / projected[..., 2] - v], axis=-1)


@pytest.fixture(scope="module")
def drive() -> Strided:
    return Strided(SyntheticSource(seed=10, length=120, height=H, width=W), 3)


@pytest.mark.parametrize("t", [3, 12, 25, 33])
def test_the_hybrid_pose_recovers_a_known_motion_on_synthetic_frames(drive, t):
    """With the exact flow and depth of a synthetic drive, rotation and translation come back."""
    poses, K = drive.poses, drive.K
    motion = np.linalg.inv(poses[t]) @ poses[t - 1]  # T_{t-1->t} from camera-to-world poses
    depth = drive.depth(t - 1)
    status, estimate = pose_from_flow(_true_flow(depth, K, motion), depth, K)
    assert status == "ok"
    angle = np.degrees(np.linalg.norm(se3_numpy.to_vec(np.linalg.inv(motion) @ estimate)[:3]))
    assert angle < 0.05
    assert np.linalg.norm(estimate[:3, 3] - motion[:3, 3]) < 0.01 * np.linalg.norm(motion[:3, 3])


def test_the_translation_comes_out_in_the_depths_unit(drive):
    poses, K = drive.poses, drive.K
    motion = np.linalg.inv(poses[10]) @ poses[9]
    depth = drive.depth(9)
    flow = _true_flow(depth, K, motion)
    _, metres = pose_from_flow(flow, depth, K)
    _, units = pose_from_flow(flow, depth / 40.0, K)
    np.testing.assert_allclose(units[:3, 3] * 40.0, metres[:3, 3], rtol=1e-9)
    np.testing.assert_allclose(units[:3, :3], metres[:3, :3], atol=1e-12)


def test_no_flow_is_no_motion_and_bad_shapes_are_named():
    K = np.array([[60.0, 0, 63.5], [0, 60.0, 31.5], [0, 0, 1]])
    status, pose = pose_from_flow(np.zeros((H, W, 2)), np.ones((H, W)), K)
    assert status == "no_motion" and np.array_equal(pose, np.eye(4))
    with pytest.raises(Exception, match="flow: expected"):
        pose_from_flow(np.zeros((H, W)), np.ones((H, W)), K)
    with pytest.raises(Exception, match="depth: expected"):
        pose_from_flow(np.zeros((H, W, 2)), np.ones((H, W + 1)), K)


def test_where_the_geometry_fails_the_agent_gives_the_learned_pose(drive):
    """A flow net that sees no motion (its last layers zeroed): every frame falls back to the model's pose."""
    torch.manual_seed(0)
    config = experiment_preset("two_stage", "smoke")
    model = VOModel.from_config(config.model).eval()
    flownet = FlowNetS.of_width(config.model.channel_scale)
    for name, parameter in flownet.decoder.named_parameters():
        if name.startswith("predict_flow2"):
            parameter.data.zero_()
    learned = StreamingVO.from_model_and_config(model, config, device="cpu")
    hybrid = HybridVO(StreamingVO.from_model_and_config(model, config, device="cpu"), flownet, (0.1, 100.0))
    env = VOSequenceEnv(drive[:6])
    obs, _ = env.reset()
    learned.reset(obs)
    hybrid.reset(obs)
    for _ in range(4):
        obs, *_ = env.step(np.zeros(6, np.float32))
        np.testing.assert_allclose(hybrid.act(obs), learned.act(obs), atol=1e-6)
    assert hybrid.statuses == ["no_motion"] * 4
