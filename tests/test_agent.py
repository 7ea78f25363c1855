"""StreamingVO: per-frame poses equal the snippet forward, re-anchoring as stage 2, constant work per frame."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.errors import LtmvoError, ShapeError
from ltmvo.geometry import se3
from ltmvo.nn.recurrent_layers import SecondLayerInputs
from ltmvo.nn.vo_model import VOModel
from tests.nn.test_nn_pose_net import VARIANTS as POSE_NET_VARIANTS

H, W = 64, 64  # the "smoke" preset's images, at its channel scale (test_nn_pose_net)
N = 7

# the paper's variants and ablations
VARIANTS = {
    name: POSE_NET_VARIANTS[name]
    for name in ("baseline", "one_layer", "two_layer", "no_pose_features", "no_depth_features", "no_memory")
}


@pytest.fixture(scope="module")
def models() -> dict[str, VOModel]:
    torch.manual_seed(0)
    return {name: VOModel.from_config(cfg).eval() for name, cfg in VARIANTS.items()}


def _frames(n: int, seed: int = 0, h: int = H, w: int = W) -> torch.Tensor:
    # smooth random images (a blurred noise field drifting sideways), so that consecutive frames
    # look alike as in a video; the networks are random, any input works for the equalities
    g = torch.Generator().manual_seed(seed)
    base = torch.nn.functional.avg_pool2d(torch.rand(1, 3, h + 8, w + 8 * n, generator=g), 5, 1, 2)
    return torch.stack([base[0, :, 4 : 4 + h, 4 * t : 4 * t + w] for t in range(n)]).clamp(0, 1)


def _window_rel(abs_poses: torch.Tensor) -> torch.Tensor:
    """T_{t-1->t} = T_{a->t} T_{a->t-1}^{-1} (T_{a->a} = I) from T_{a->t} ``[T, 4, 4]``."""
    previous = torch.cat([torch.eye(4, dtype=abs_poses.dtype)[None], abs_poses[:-1]])
    return abs_poses @ se3.inverse(previous)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_first_snippet_equals_the_snippet_forward(models, name):
    model = models[name]
    frames = _frames(N)
    with torch.no_grad():
        poses = model(frames[None]).poses
    agent = StreamingVO(model, snippet_length=N)
    agent.reset(frames[0])
    actions = np.stack([agent.act(frames[t]) for t in range(1, N)])
    assert actions.shape == (N - 1, 6) and actions.dtype == np.float32
    matrices = agent.run(frames)
    assert matrices.shape == (N - 1, 4, 4) and matrices.dtype == np.float64
    if model.has_second_layer:
        expected = _window_rel(poses["abs"][0].double())
        # the test tells the layers apart: the first layer's poses are not the second's
        assert not torch.allclose(expected, poses["rel"][0].double(), atol=1e-4)
    else:
        expected = poses["rel"][0].double()
        torch.testing.assert_close(torch.from_numpy(actions), poses["rel_vec"][0], atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.from_numpy(matrices), expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(se3.from_vec(torch.from_numpy(actions).double()), expected, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["two_layer", "no_pose_features", "no_depth_features", "no_memory"])
def test_reanchoring_matches_stage2_chaining_of_snippets(models, name):
    """Over 15 frames (windows 0..6, 6..12, 12..14) the agent equals the second layer run, as stage 2 runs
    it, on the cached inputs of each window with its state carried, and the manual step/reanchor loop."""
    model = models[name]
    net = model.pose_net
    frames = _frames(15, seed=1)
    agent = StreamingVO(model, snippet_length=N)
    agent.reset(frames[0])
    actions, anchors = [], []
    for t in range(1, 15):
        actions.append(agent.act(frames[t]))
        anchors.append(agent.anchor)
    # a(t) = 6 ceil(t / 6) - 6 is the window of frame t; after frames 6 and 12 the anchor moves on
    assert [6 * math.ceil(t / 6) - 6 for t in range(1, 15)] == [0] * 6 + [6] * 6 + [12] * 2
    assert anchors == [0] * 5 + [6] * 6 + [12] * 3
    got = se3.from_vec(torch.from_numpy(np.stack(actions)).double())

    with torch.no_grad():
        depth = model.depth_net.encoder(frames)[-1] if net.uses_depth else None
        rel_feats = net.encoder(frames[:-1], frames[1:])
        _, hidden, _ = net.first.forward_sequence(rel_feats[None])  # layer 1 never resets
        state, expected = None, []
        for a in (0, 6, 12):
            stop = min(a + N, 15)
            current = frames[a + 1 : stop]
            inputs = SecondLayerInputs(
                hidden[:, a : stop - 1],
                net.encoder(frames[a].expand_as(current), current)[None] if net.second.use_pose_features else None,
                depth[a : a + 1] if depth is not None else None,
                depth[a + 1 : stop][None] if depth is not None else None,
            )
            out, state = net.second.forward_sequence(inputs, state)
            expected.append(_window_rel(out["abs"][0].double()))
        expected = torch.cat(expected)
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=0)

        # the same with the streaming primitives of the pose net
        manual = net.init_state(frames[:1], None if depth is None else depth[:1])
        previous, loop = torch.eye(4, dtype=torch.float64), []
        for t in range(1, 15):
            out, manual = net.step(frames[t : t + 1], manual, None if depth is None else depth[t : t + 1])
            current = out["abs"][0].double()
            loop.append(current @ se3.inverse(previous))
            previous = current
            if t % (N - 1) == 0:
                manual, previous = net.reanchor(manual), torch.eye(4, dtype=torch.float64)
        torch.testing.assert_close(got, torch.stack(loop), atol=1e-5, rtol=0)
    # without re-anchoring, frame 7 would be related to frame 0, not 6, and its answer would differ
    with torch.no_grad():
        never, abs_poses = net.init_state(frames[:1], None if depth is None else depth[:1]), []
        for t in range(1, 8):
            out, never = net.step(frames[t : t + 1], never, None if depth is None else depth[t : t + 1])
            abs_poses.append(out["abs"][0].double())
    assert not torch.allclose(abs_poses[6] @ se3.inverse(abs_poses[5]), expected[6], atol=1e-4)


@pytest.mark.parametrize("name", ["baseline", "one_layer"])
def test_without_second_layer_the_stream_equals_one_long_snippet(models, name):
    # the first layer's state runs on over the whole sequence, never reset, past any window
    model = models[name]
    frames = _frames(15, seed=2)
    with torch.no_grad():
        expected = model(frames[None]).poses["rel"][0].double()
    got = StreamingVO(model, snippet_length=N).run(frames)
    torch.testing.assert_close(torch.from_numpy(got), expected, atol=1e-5, rtol=0)


class _Calls:
    def __init__(self, module: torch.nn.Module) -> None:
        self.batch_sizes: list[int] = []
        self.handle = module.register_forward_hook(lambda m, args, out: self.batch_sizes.append(args[0].shape[0]))

    def take(self) -> list[int]:
        out, self.batch_sizes = self.batch_sizes, []
        return out


@pytest.mark.parametrize("name", list(VARIANTS))
def test_constant_work_per_frame(models, name):
    model = models[name]
    cfg = VARIANTS[name]
    two_layer = cfg.pose_net == "two_layer"
    frames = _frames(20, seed=3)
    agent = StreamingVO(model, snippet_length=N)
    denc, decoder = _Calls(model.depth_net.encoder), _Calls(model.depth_net.decoder)
    penc = _Calls(model.pose_net.encoder)
    try:
        agent.reset(frames[0])
        assert denc.take() == ([1] if two_layer and cfg.use_depth_features else [])
        penc.take()
        for t in range(1, 20):
            agent.act(frames[t])
            # one new frame: one DEnc call where the pose net reads DEnc, never the decoder
            assert denc.take() == ([1] if two_layer and cfg.use_depth_features else [])
            assert decoder.take() == []
            # (I_{t-1}, I_t) and, two-layer with pose features, (I_a, I_t) unless t = a + 1: one call
            first_of_window = (t - 1) % (N - 1) == 0
            wants_anchor_pair = two_layer and cfg.use_pose_features and not first_of_window
            assert penc.take() == [1 + wants_anchor_pair]
        if two_layer and cfg.use_memory:
            assert len(agent._state.second.memory) == cfg.memory_capacity  # bounded, not growing with t
    finally:
        for calls in (denc, decoder, penc):
            calls.handle.remove()


def test_observations_are_resized_and_all_input_forms_agree(models):
    model = models["two_layer"]
    big = (_frames(4, seed=4, h=96, w=160).permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)
    small = np.stack([cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA) for img in big])
    K = np.eye(3, dtype=np.float32)
    agent = StreamingVO(model, snippet_length=N, image_size=(H, W))
    from_dicts = agent.run([{"image": img, "intrinsics": K} for img in big])
    from_small = StreamingVO(model, snippet_length=N).run(list(small))
    np.testing.assert_allclose(from_dicts, from_small, atol=1e-6, rtol=0)
    tensors = torch.from_numpy(small).permute(0, 3, 1, 2).float() / 255.0
    np.testing.assert_allclose(StreamingVO(model).run(tensors), from_small, atol=1e-6, rtol=0)
    # a float tensor of another size is area-resized as well
    big_tensors = torch.from_numpy(big).permute(0, 3, 1, 2).float() / 255.0
    np.testing.assert_allclose(agent.run(big_tensors), from_small, atol=1e-4, rtol=0)
    assert agent.image_size == (H, W)
    # and without a size given, the first frame fixes it
    free = StreamingVO(model)
    free.reset(small[0])
    assert free.image_size == (H, W)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_depth_encoder_is_a_folded_copy_made_at_reset_where_depth_is_read(models, name):
    model = models[name]
    agent = StreamingVO(model, snippet_length=N)
    assert agent.depth_encoder is None  # before reset
    frames = _frames(2, seed=3)
    agent.reset(frames[0])
    reads_depth = VARIANTS[name].pose_net == "two_layer" and VARIANTS[name].use_depth_features
    if not reads_depth:
        assert agent.depth_encoder is None
        return
    folded = agent.depth_encoder
    assert folded is not model.depth_net.encoder
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    with torch.no_grad():
        torch.testing.assert_close(folded(frames[:1])[-1], model.depth_net.encoder(frames[:1])[-1], atol=1e-4, rtol=0)
    agent.reset(frames[1])
    assert agent.depth_encoder is not folded  # made anew: the model may have trained in between


def test_reset_restarts_the_stream_and_sets_eval_mode(models):
    model = models["two_layer"]
    frames = _frames(9, seed=5)
    agent = StreamingVO(model, snippet_length=N)
    first = agent.run(frames)
    model.train()
    try:
        second = agent.run(frames)  # reset() puts the model back into eval mode
        assert not model.training and not any(m.training for m in model.modules())
    finally:
        model.eval()
    np.testing.assert_array_equal(first, second)
    assert agent.frames_seen == 9


def test_bad_use_is_refused(models):
    model = models["one_layer"]
    agent = StreamingVO(model)
    with pytest.raises(LtmvoError, match="reset"):
        agent.act(np.zeros((H, W, 3), np.uint8))
    with pytest.raises(ShapeError, match="observation"):
        agent.reset(np.zeros((H, W), np.uint8))
    with pytest.raises(ShapeError, match="observation"):
        agent.reset(np.zeros((H, W, 3), np.float32))
    with pytest.raises(ShapeError, match="observation"):
        agent.reset(torch.zeros(H, W, 3))
    with pytest.raises(ValueError, match="'image'"):
        agent.reset({"intrinsics": np.eye(3)})
    with pytest.raises(TypeError, match="observation"):
        agent.reset([1, 2, 3])
    with pytest.raises(ValueError, match="snippet_length"):
        StreamingVO(model, snippet_length=1)
    with pytest.raises(ValueError, match="image_size"):
        StreamingVO(model, image_size=(64, 0))
    with pytest.raises(TypeError, match="VOModel"):
        StreamingVO(model.pose_net)
    with pytest.raises(ValueError, match="at least one frame"):
        agent.run([])
    # a failed reset ends the previous stream instead of continuing it
    agent.run(_frames(3))
    with pytest.raises(ShapeError):
        agent.reset(np.zeros((H, W, 4), np.uint8))
    with pytest.raises(LtmvoError, match="reset"):
        agent.act(np.zeros((H, W, 3), np.uint8))


def test_from_checkpoint_round_trip(tmp_path):
    checkpoints = pytest.importorskip("ltmvo.checkpoints")
    config = experiment_preset("two_layer", "smoke")
    torch.manual_seed(1)
    model = VOModel.from_config(config.model)
    path = tmp_path / "model.pt"
    checkpoints.save_checkpoint(path, model, config, stage=1)
    loaded = StreamingVO.from_checkpoint(path)
    assert loaded.snippet_length == config.data.snippet_length
    assert loaded.image_size == (config.data.height, config.data.width)
    frames = _frames(9, seed=6, h=96, w=96)  # resized to the checkpoint's 64 x 64
    in_memory = StreamingVO.from_model_and_config(model, config)
    np.testing.assert_array_equal(loaded.run(frames), in_memory.run(frames))
    loaded.reset(frames[0])
    in_memory.reset(frames[0])
    for t in range(1, 9):
        np.testing.assert_array_equal(loaded.act(frames[t]), in_memory.act(frames[t]))
