"""ltmvo.pose_refinement: photometric alignment of a frame pair through a fixed depth; the refined agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.sources import Strided
from envs.sources.synthetic import SyntheticSource
from envs.vo_sequence import VOSequenceEnv
from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.errors import ShapeError
from ltmvo.geometry import se3_numpy
from ltmvo.nn.vo_model import VOModel
from ltmvo.pose_refinement import RefinedVO, RefinementConfig, alignment_error, refine_pose

H, W = 64, 128


@pytest.fixture(scope="module")
def drive() -> Strided:
    return Strided(SyntheticSource(seed=10, length=120, height=H, width=W), 3)


def _image(source, index: int) -> torch.Tensor:
    return torch.from_numpy(source.image(index)).permute(2, 0, 1).float() / 255.0


def _pair(drive, t: int) -> tuple[np.ndarray, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(true T_{t-1->t}, I_{t-1}, I_t, exact D_t, K) of a synthetic drive."""
    truth = np.linalg.inv(drive.poses[t]) @ drive.poses[t - 1]
    depth = torch.from_numpy(drive.depth(t)).float()
    return truth, _image(drive, t - 1), _image(drive, t), depth, torch.tensor(drive.K, dtype=torch.float32)


def _perturbed(truth: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The truth off by about 0.6 degrees and 44 % of its translation (times ``scale``)."""
    step = np.linalg.norm(truth[:3, 3])
    offset = np.array([0.003, 0.01, 0.003, 0.3 * step, 0.1 * step, 0.3 * step]) * scale
    return se3_numpy.from_vec(se3_numpy.to_vec(truth) + offset)


def _errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error relative to the true step)."""
    angle = np.degrees(np.linalg.norm(se3_numpy.to_vec(np.linalg.inv(truth) @ estimate)[:3]))
    return float(angle), float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) / np.linalg.norm(truth[:3, 3]))


@pytest.mark.parametrize("t", [3, 12, 25, 33])
def test_refinement_recovers_a_known_motion_on_synthetic_frames(drive, t):
    """From a start 0.6 degrees and 44 % of the step away, with the exact depth, the pose comes back
    to within 0.3 degrees and 6 % (the frames are renders, not warps of each other)."""
    truth, previous, current, depth, K = _pair(drive, t)
    start = _perturbed(truth)
    refined, before, after = refine_pose(
        torch.from_numpy(start), previous, current, depth, K, RefinementConfig(levels=3)
    )
    angle, translation = _errors(refined.numpy(), truth)
    assert _errors(start, truth) == pytest.approx((0.62, 0.44), abs=0.01)
    assert angle < 0.3 and translation < 0.06
    assert after < 0.5 * before


def test_one_level_refines_a_near_start_and_the_pyramid_reaches_further(drive):
    """At frame 12 both come to within 2 % of the step from 22 % away; from 44 % one level stays
    in a wrong minimum, which the coarse levels of the pyramid avoid."""
    truth, previous, current, depth, K = _pair(drive, 12)
    near = torch.from_numpy(_perturbed(truth, 0.5))
    assert _errors(refine_pose(near, previous, current, depth, K)[0].numpy(), truth)[1] < 0.02
    far, pyramid = torch.from_numpy(_perturbed(truth)), RefinementConfig(levels=3)
    assert _errors(refine_pose(far, previous, current, depth, K)[0].numpy(), truth)[1] > 0.3
    assert _errors(refine_pose(far, previous, current, depth, K, pyramid)[0].numpy(), truth)[1] < 0.02


@pytest.mark.parametrize("cx", [-5.0, 83.5])
def test_a_wrong_K_gives_another_pose(drive, cx):
    """A principal point off by 69 or 20 pixels: the rotation or the translation goes wrong. (A
    wrong focal length would not show here: the flow of a forward motion does not depend on it.)"""
    truth, previous, current, depth, K = _pair(drive, 12)
    start = torch.from_numpy(_perturbed(truth, 0.5))
    right = _errors(refine_pose(start, previous, current, depth, K)[0].numpy(), truth)
    wrong_K = K.clone()
    wrong_K[0, 2] = cx
    wrong = _errors(refine_pose(start, previous, current, depth, wrong_K)[0].numpy(), truth)
    assert right[0] < 0.2 and right[1] < 0.02
    assert wrong[0] > 5 * right[0] or wrong[1] > 5 * right[1]


def test_the_translation_comes_out_in_the_depths_unit(drive):
    """Depth and starting translation both 40x smaller: the same alignment, a 40x shorter step."""
    truth, previous, current, depth, K = _pair(drive, 12)
    start = _perturbed(truth, 0.25)
    metres = refine_pose(torch.from_numpy(start).double(), previous.double(), current.double(), depth.double(), K)[0]
    start[:3, 3] /= 40.0
    units = refine_pose(torch.from_numpy(start).double(), previous.double(), current.double(), depth.double() / 40, K)
    np.testing.assert_allclose(units[0][:3, :3].numpy(), metres[:3, :3].numpy(), atol=2e-4)
    np.testing.assert_allclose(units[0][:3, 3].numpy() * 40.0, metres[:3, 3].numpy(), rtol=0.02, atol=2e-3)


@settings(max_examples=12, deadline=None)
@given(
    offset=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    t=st.sampled_from([5, 18, 30]),
)
def test_the_refined_error_is_never_above_the_starting_one(drive, offset, t):
    truth, previous, current, depth, K = _pair(drive, t)
    start = se3_numpy.from_vec(se3_numpy.to_vec(truth) + np.array(offset) * [0.02, 0.02, 0.02, 1.0, 1.0, 1.0])
    refined, before, after = refine_pose(
        torch.from_numpy(start), previous, current, depth, K, RefinementConfig(iterations=5)
    )
    assert after <= before
    T_start = torch.from_numpy(np.linalg.inv(start)).float()[None]
    # the start goes through se(3) log and exp in float32: equal to a few ulps
    assert before == pytest.approx(
        float(alignment_error(T_start, current[None], previous[None], depth[None, None], K[None])), rel=1e-5
    )
    assert np.isfinite(refined.numpy()).all()


def test_pixels_warped_out_of_view_count_as_the_largest_error():
    """A shift that moves every pixel out of the image: each takes its unwarped error, the mean of the identity's."""
    torch.manual_seed(0)
    target, source = torch.rand(1, 3, 16, 32), torch.rand(1, 3, 16, 32)
    K = torch.tensor([[[20.0, 0, 15.5], [0, 20.0, 7.5], [0, 0, 1]]])
    away = torch.eye(4)[None]
    away[0, 0, 3] = 100.0
    identity = alignment_error(torch.eye(4)[None], target, source, torch.full((1, 1, 16, 32), 1e9), K)
    assert float(alignment_error(away, target, source, torch.ones(1, 1, 16, 32), K)) == pytest.approx(float(identity))


def test_bad_arguments_are_named():
    image, K = torch.rand(3, 16, 32), torch.eye(3)
    with pytest.raises(ShapeError, match="depth_current"):
        refine_pose(torch.eye(4), image, image, torch.ones(16, 31), K)
    with pytest.raises(ShapeError, match="current"):
        refine_pose(torch.eye(4), image, torch.rand(3, 16, 16), torch.ones(16, 32), K)
    with pytest.raises(ShapeError, match="T_init"):
        refine_pose(torch.eye(3), image, image, torch.ones(16, 32), K)
    for field, value in (("iterations", 0), ("levels", True), ("alpha", 1.5), ("norm", "l3")):
        with pytest.raises(ValueError, match=field):
            RefinementConfig(**{field: value})


def test_the_refined_agent_streams_lower_errors_than_the_learned_pose(drive):
    torch.manual_seed(0)
    config = experiment_preset("two_stage", "smoke")
    model = VOModel.from_config(config.model).eval()
    learned = StreamingVO.from_model_and_config(model, config, device="cpu")
    refined = RefinedVO(StreamingVO.from_model_and_config(model, config, device="cpu"), (0.1, 100.0))
    env = VOSequenceEnv(drive[:5])
    obs, _ = env.reset()
    learned.reset(obs)
    refined.reset(obs)
    for _ in range(4):
        obs, *_ = env.step(np.zeros(6, np.float32))
        pose, start = refined.act(obs), learned.act(obs)
        assert pose.shape == (6,) and np.isfinite(pose).all()
        assert not np.allclose(pose, start, atol=1e-6)
    assert len(refined.errors) == 4 and all(final < initial for initial, final in refined.errors)
    with pytest.raises(ValueError, match="intrinsics"):
        refined.act(obs["image"])


def test_observations_at_another_size_are_refined_at_the_working_size_with_K_scaled(drive):
    """Frames given at twice the size (each pixel doubled, so that the area resize gives them back
    exactly) with K of that size: the same poses as at the working size."""
    from ltmvo.geometry.camera import scale_intrinsics

    torch.manual_seed(0)
    config = experiment_preset("two_stage", "smoke")
    model = VOModel.from_config(config.model).eval()
    K_large = scale_intrinsics(torch.from_numpy(drive.K), 2.0, 2.0).numpy()
    poses = {}
    for size in ("working", "large"):
        agent = RefinedVO(StreamingVO.from_model_and_config(model, config, device="cpu"), (0.1, 100.0))
        for t in range(4):
            image, K = drive.image(t), drive.K
            if size == "large":
                image, K = image.repeat(2, axis=0).repeat(2, axis=1), K_large
            observation = {"image": image, "intrinsics": K}
            if t == 0:
                agent.reset(observation)
            else:
                poses.setdefault(size, []).append(agent.act(observation))
    np.testing.assert_allclose(poses["large"], poses["working"], atol=1e-5)
