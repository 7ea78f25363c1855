"""Pose nets: shapes, streaming == snippet, gradients per variant, ablation inputs, second layer alone."""

from __future__ import annotations

import copy

import pytest
import torch

from ltmvo.config import ModelConfig
from ltmvo.errors import ShapeError
from ltmvo.geometry import se3
from ltmvo.nn.depth_net import DepthNet
from ltmvo.nn.memory import memory_readout
from ltmvo.nn.pose_net import PairPoseNet, RecurrentPoseNet, build_pose_net
from ltmvo.nn.recurrent_layers import SecondLayer, SecondLayerInputs

WIDTH = 0.0625  # the "smoke" size: PEnc 64 channels, hidden 16
H, W = 64, 64

VARIANTS = {
    "baseline": ModelConfig(pose_net="baseline", channel_scale=WIDTH),
    "one_layer": ModelConfig(pose_net="one_layer", channel_scale=WIDTH),
    "two_layer": ModelConfig(channel_scale=WIDTH),
    "no_memory": ModelConfig(channel_scale=WIDTH, use_memory=False),
    "no_pose_features": ModelConfig(channel_scale=WIDTH, use_pose_features=False),
    "no_depth_features": ModelConfig(channel_scale=WIDTH, use_depth_features=False),
    "query_current": ModelConfig(channel_scale=WIDTH, memory_query="current_first_layer"),
    "residual": ModelConfig(channel_scale=WIDTH, second_layer_residual=True),
}


def _inputs(b: int = 2, n: int = 5, h: int = H, w: int = W, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(b, n, 3, h, w, generator=g)
    depth = torch.rand(b, n, max(1, round(512 * WIDTH)), h // 32, w // 32, generator=g)
    return frames, depth


@pytest.fixture(scope="module")
def nets() -> dict[str, torch.nn.Module]:
    torch.manual_seed(0)
    return {name: build_pose_net(cfg) for name, cfg in VARIANTS.items()}


@pytest.mark.parametrize("name", list(VARIANTS))
@pytest.mark.parametrize(("n", "h", "w"), [(3, 64, 64), (5, 64, 128), (2, 128, 96)])
def test_output_shapes(nets, name, n, h, w):
    frames, depth = _inputs(2, n, h, w)
    out = nets[name](frames, depth)
    assert out["rel"].shape == (2, n - 1, 4, 4) and out["rel_vec"].shape == (2, n - 1, 6)
    torch.testing.assert_close(out["rel"], se3.from_vec(out["rel_vec"]))
    two_layer = VARIANTS[name].pose_net == "two_layer"
    assert ("abs" in out) == two_layer
    if two_layer:
        assert out["abs"].shape == (2, n - 1, 4, 4)
        torch.testing.assert_close(out["abs"], se3.from_vec(out["abs_vec"]))
    assert ("memory_weights" in out) == (two_layer and VARIANTS[name].use_memory)
    if "memory_weights" in out:
        weights = out["memory_weights"]
        assert weights.shape == (2, n - 1, 7)
        torch.testing.assert_close(weights.sum(-1), torch.ones(2, n - 1))
        # at step t there are t slots (H_1 .. H_t); the rest is padding
        for t in range(n - 1):
            assert bool((weights[:, t, t + 1 :] == 0).all()) and bool((weights[:, t, : t + 1] > 0).all())


def test_outputs_start_small():
    # head * 0.01: an untrained net predicts near-identity motion, as Monodepth2's
    with torch.no_grad():
        out = build_pose_net(VARIANTS["two_layer"])(*_inputs())
    assert float(out["rel_vec"].abs().max()) < 0.05 and float(out["abs_vec"].abs().max()) < 0.05


class _EncoderCalls:
    """Records the (earlier, later) frames the pose encoder is run on."""

    def __init__(self, encoder: torch.nn.Module) -> None:
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []
        self.handle = encoder.register_forward_hook(lambda m, args, out: self.calls.append(args))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_streaming_equals_snippet_and_encodes_only_new_pairs(nets, name):
    net = nets[name]
    frames, depth = _inputs(2, 6)
    with torch.no_grad():
        snippet = net(frames, depth)
        state = net.init_state(frames[:, 0], depth[:, 0])
        recorder = _EncoderCalls(net.encoder)
        try:
            for t in range(1, frames.shape[1]):
                recorder.calls.clear()
                previous = state
                out, state = net.step(frames[:, t], state, depth[:, t])
                for key, value in out.items():
                    torch.testing.assert_close(value, snippet[key][:, t - 1, ..., : value.shape[-1]], atol=1e-5, rtol=0)
                # only the new frame's pairs: (I_{t-1}, I_t) and, if fused, (I_0, I_t) (the same pair at t = 1),
                # both in one encoder call
                wants_anchor = VARIANTS[name].pose_net == "two_layer" and VARIANTS[name].use_pose_features and t > 1
                assert len(recorder.calls) == 1
                earlier, later = recorder.calls[0]
                expected = [frames[:, t - 1], frames[:, 0]] if wants_anchor else [frames[:, t - 1]]
                assert torch.equal(earlier, torch.cat(expected))
                assert torch.equal(later, torch.cat([frames[:, t]] * len(expected)))
                # the host-side route: the same outputs less the 4x4 matrices
                vectors_only, _ = net.step(frames[:, t], previous, depth[:, t], matrices=False)
                assert set(vectors_only) == set(out) - {"rel", "abs"}
                for key, value in vectors_only.items():
                    torch.testing.assert_close(value, out[key], atol=0, rtol=0)
        finally:
            recorder.handle.remove()


def test_reanchor_keeps_recurrent_state_and_starts_from_the_last_frame(nets):
    net = nets["two_layer"]
    frames, depth = _inputs(1, 5)
    with torch.no_grad():
        state = net.init_state(frames[:, 0], depth[:, 0])
        for t in range(1, 4):
            _, state = net.step(frames[:, t], state, depth[:, t])
        moved = net.reanchor(state)
        assert moved.t == 0 and torch.equal(moved.anchor, frames[:, 3]) and torch.equal(moved.anchor_depth, depth[:, 3])
        assert moved.first is state.first
        assert moved.second.lstm is state.second.lstm and moved.second.memory is state.second.memory
        out, after = net.step(frames[:, 4], moved, depth[:, 4])
        assert after.t == 1 and len(after.second.memory) == 4
        # T^_{0->1} of the new snippet differs from what the old anchor would give
        old, _ = net.step(frames[:, 4], state, depth[:, 4])
        torch.testing.assert_close(out["rel_vec"], old["rel_vec"])
        assert not torch.allclose(out["abs_vec"], old["abs_vec"])


@pytest.mark.parametrize("name", list(VARIANTS))
def test_gradients_reach_every_trainable_parameter(name):
    torch.manual_seed(1)
    cfg = VARIANTS[name]
    pose_net, depth_net = build_pose_net(cfg), DepthNet(18, WIDTH)
    frames, _ = _inputs(2, 4)
    _, feats = depth_net(frames.flatten(0, 1))
    out = pose_net(frames, feats[-1].view(2, 4, *feats[-1].shape[1:]))
    loss = sum((v**2).sum() for k, v in out.items() if k.endswith("_vec"))
    loss.backward()
    for pname, p in pose_net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, pname
    depth_reached = depth_net.encoder.layer4[1].conv2.weight.grad
    if cfg.pose_net == "two_layer" and cfg.use_depth_features:
        assert depth_reached is not None and depth_reached.abs().sum() > 0
    else:
        assert depth_reached is None


def _second_layer(**flags) -> SecondLayer:
    torch.manual_seed(2)
    return SecondLayer(16, 64, 32, 16, 16, 3, **flags)


def _second_inputs(seed: int = 0, t: int = 3) -> SecondLayerInputs:
    g = torch.Generator().manual_seed(seed)
    return SecondLayerInputs(
        first_hidden=torch.randn(2, t, 16, 1, 2, generator=g),
        pose_features=torch.randn(2, t, 64, 1, 2, generator=g),
        depth_anchor=torch.randn(2, 32, 2, 4, generator=g),
        depth_current=torch.randn(2, t, 32, 2, 4, generator=g),
    )


@pytest.mark.parametrize(
    ("flag", "field"),
    [
        ("use_pose_features", "pose_features"),
        ("use_depth_features", "depth_anchor"),
        ("use_depth_features", "depth_current"),
    ],
)
def test_ablation_flags_decide_what_the_second_layer_sees(flag, field):
    inputs = _second_inputs()
    changed = SecondLayerInputs(**{**vars(inputs), field: getattr(inputs, field) + 1.0})
    for on in (True, False):
        layer = _second_layer(**{flag: on})
        with torch.no_grad():
            a = layer.forward_sequence(inputs)[0]["abs_vec"]
            b = layer.forward_sequence(changed)[0]["abs_vec"]
        assert torch.allclose(a, b) != on, (flag, field, on)
    assert _second_layer(use_pose_features=False).fuse[0].in_channels == 16 + 2 * 32
    assert _second_layer(use_depth_features=False).fuse[0].in_channels == 16 + 64


def test_without_memory_the_second_layer_reads_the_current_state_only():
    inputs = _second_inputs()
    fresh = {}
    for use_memory in (True, False):
        layer = _second_layer(use_memory=use_memory)
        with torch.no_grad():
            _, state = layer.forward_sequence(inputs)
            step = {
                "pose_feature": inputs.pose_features[:, 0],
                "depth_anchor": inputs.depth_anchor,
                "depth_current": inputs.depth_current[:, 0],
            }
            h = inputs.first_hidden[:, 0]
            a, w, _ = layer.step(h, state, **step)
            # same recurrent state, different memory contents
            emptied = type(state)(state.lstm, layer.init_state().memory)
            b, _, _ = layer.step(h, emptied, **step)
        assert torch.allclose(a, b) != use_memory
        assert (w is None) != use_memory
        # from a fresh state: a memory holding only H_t reads out H_t itself, which is what
        # "w/o memory" feeds (same seed and shapes, so the same parameters)
        fresh[use_memory] = layer.step(h, layer.init_state(), **step)[0]
    torch.testing.assert_close(fresh[False], fresh[True])


@pytest.mark.parametrize("query", ["prev_second_layer", "current_first_layer"])
def test_memory_query_selects_the_readout_query(query):
    layer = _second_layer(memory_query=query)
    inputs = _second_inputs()
    with torch.no_grad():
        _, state = layer.forward_sequence(
            SecondLayerInputs(
                inputs.first_hidden[:, :2],
                inputs.pose_features[:, :2],
                inputs.depth_anchor,
                inputs.depth_current[:, :2],
            )
        )
        h = inputs.first_hidden[:, 2]
        _, weights, after = layer.step(
            h,
            state,
            pose_feature=inputs.pose_features[:, 2],
            depth_anchor=inputs.depth_anchor,
            depth_current=inputs.depth_current[:, 2],
        )
    q = h if query == "current_first_layer" else state.lstm[0]
    _, expected = memory_readout(q, after.memory.stacked())
    torch.testing.assert_close(weights, expected)
    assert after.memory.stacked().shape[1] == 3


def test_second_layer_runs_alone_from_extracted_inputs(nets):
    net = nets["two_layer"]
    frames, depth = _inputs(2, 5)
    with torch.no_grad():
        full = net(frames, depth)
        inputs = net.second_layer_inputs(frames, depth)
    assert inputs.first_hidden.shape == (2, 4, 16, 1, 1)
    assert inputs.pose_features.shape == (2, 4, 64, 1, 1)
    assert inputs.depth_anchor.shape == (2, 32, 2, 2) and inputs.depth_current.shape == (2, 4, 32, 2, 2)
    alone = copy.deepcopy(net.second)  # no encoder, no first layer
    out, _ = alone.forward_sequence(inputs)
    for key in ("abs", "abs_vec", "memory_weights"):
        torch.testing.assert_close(out[key], full[key], atol=1e-6, rtol=0)
    out["abs_vec"].pow(2).sum().backward()
    assert all(p.grad is not None for p in alone.parameters())
    assert all(p.grad is None for p in net.parameters())


def test_second_layer_state_carries_across_snippets():
    layer = _second_layer()
    inputs = _second_inputs(t=4)
    with torch.no_grad():
        whole, _ = layer.forward_sequence(inputs)
        first, state = layer.forward_sequence(
            SecondLayerInputs(
                inputs.first_hidden[:, :2],
                inputs.pose_features[:, :2],
                inputs.depth_anchor,
                inputs.depth_current[:, :2],
            )
        )
        second, _ = layer.forward_sequence(
            SecondLayerInputs(
                inputs.first_hidden[:, 2:],
                inputs.pose_features[:, 2:],
                inputs.depth_anchor,
                inputs.depth_current[:, 2:],
            ),
            state,
        )
    torch.testing.assert_close(torch.cat([first["abs_vec"], second["abs_vec"]], 1), whole["abs_vec"])


def test_pair_pose_net_is_directional():
    net = PairPoseNet(WIDTH)
    frames, _ = _inputs(1, 2)
    forward = net(frames)["rel_vec"]
    backward = net(frames.flip(1))["rel_vec"]
    assert not torch.allclose(forward, backward)
    torch.testing.assert_close(net.pair(frames[:, 0], frames[:, 1]), forward[:, 0])


def test_bad_inputs_are_refused(nets):
    frames, depth = _inputs(2, 4)
    with pytest.raises(ValueError, match="depth_features"):
        nets["two_layer"](frames)
    with pytest.raises(ValueError, match="depth_feature"):
        nets["two_layer"].init_state(frames[:, 0])
    with pytest.raises(ShapeError, match="depth_features"):
        nets["two_layer"](frames, depth[:, :, :5])
    with pytest.raises(ShapeError, match="frames"):
        nets["one_layer"](frames[:, :1])
    with pytest.raises(ShapeError, match="frames"):
        nets["baseline"](frames[0])
    with pytest.raises(ValueError, match="one-layer"):
        nets["one_layer"].second_layer_inputs(frames)
    # depth features are optional where unused
    assert "abs" in nets["no_depth_features"](frames)
    with pytest.raises(ValueError, match="hidden_channels"):
        RecurrentPoseNet(2, WIDTH, hidden_channels=256, second_hidden_channels=128)


def test_build_from_config_uses_sizes_and_flags():
    cfg = ModelConfig(
        channel_scale=0.125,
        hidden_channels=128,
        second_hidden_channels=128,
        fusion_channels=64,
        reduce_channels=64,
        kernel_size=5,
        memory_capacity=11,
        use_depth_features=False,
    )
    net = build_pose_net(cfg)
    assert isinstance(net, RecurrentPoseNet) and net.layers == 2
    assert net.encoder.out_channels == 128
    assert net.first.reduce[0].out_channels == 8 and net.first.lstm.hidden_channels == 16
    assert net.first.lstm.conv.kernel_size == (5, 5)
    assert net.second.lstm.hidden_channels == 16 and net.second.fuse[0].out_channels == 8
    assert net.second.memory_capacity == 11 and not net.uses_depth
    assert build_pose_net(ModelConfig(pose_net="one_layer")).second is None
    assert isinstance(build_pose_net(ModelConfig(pose_net="baseline", channel_scale=WIDTH)), PairPoseNet)


def test_paper_sizes():
    net = RecurrentPoseNet(2, 1.0)
    assert net.first.reduce[0].in_channels == 1024 and net.first.reduce[0].out_channels == 256
    assert net.first.lstm.hidden_channels == 256 and net.second.lstm.hidden_channels == 256
    # fusion: PEnc(I_0, I_t) 1024 + DEnc(I_0), DEnc(I_t) 2 x 512 + M_t 256 -> 256, 3x3
    assert net.second.fuse[0].weight.shape == (256, 1024 + 2 * 512 + 256, 3, 3)


def test_the_first_layers_skip_path_feeds_g1_the_reduced_feature_beside_the_cell():
    import torch

    from ltmvo.nn.recurrent_layers import FirstLayer

    torch.manual_seed(0)
    plain, skip = FirstLayer(16, 8, 4), FirstLayer(16, 8, 4, skip=True)
    assert plain.head.fc.in_features == 4 and skip.head.fc.in_features == 4 + 8
    feature = torch.rand(2, 16, 2, 3)
    with torch.no_grad():  # a cell whose gates ignore their input: its output is a constant
        for layer in (plain, skip):
            layer.lstm.conv.weight.zero_()
    (plain_a, state), (plain_b, _) = plain.step(feature, None), plain.step(feature * 2, None)
    (skip_a, _), (skip_b, _) = skip.step(feature, None), skip.step(feature * 2, None)
    torch.testing.assert_close(plain_a, plain_b)  # g1 of the paper sees nothing of the input
    assert (skip_a - skip_b).abs().max() > 1e-4  # the skip path still carries the motion feature
    assert state[0].shape == (2, 4, 2, 3)  # the recurrent state is the cell's alone


def test_a_residual_second_layer_corrects_the_first_layers_chained_poses():
    from ltmvo.geometry import se3

    torch.manual_seed(0)
    net = build_pose_net(ModelConfig(channel_scale=WIDTH, second_layer_residual=True))
    frames, depth = _inputs(2, 5)
    with torch.no_grad():
        net.second.head.fc.weight.zero_()
        net.second.head.fc.bias.zero_()  # no correction: T^_{0->t} is the chained first layer
        out = net(frames, depth)
        chained, poses = torch.eye(4).expand(2, 4, 4), []
        for t in range(4):
            chained = out["rel"][:, t] @ chained
            poses.append(chained)
        torch.testing.assert_close(out["abs"], torch.stack(poses, 1), atol=1e-5, rtol=0)
        torch.testing.assert_close(out["abs_vec"], se3.to_vec(out["abs"]), atol=1e-6, rtol=0)
        net.second.head.fc.bias.fill_(1.0)  # a correction moves T^_{0->t} away from the chain
        assert not torch.allclose(net(frames, depth)["abs"], out["abs"], atol=1e-4)
        # a new window (reanchor) restarts the chain: its first pose is the correction times T^_{t-1->t}
        state = net.init_state(frames[:, 0], depth[:, 0])
        for t in range(1, 3):
            _, state = net.step(frames[:, t], state, depth[:, t])
        step, _ = net.step(frames[:, 3], net.reanchor(state), depth[:, 3])
        correction = se3.from_vec(torch.full((2, 6), 0.01))
        torch.testing.assert_close(step["abs"], correction @ step["rel"], atol=1e-5, rtol=0)


def test_a_residual_second_layer_needs_the_first_layers_poses():
    layer = build_pose_net(ModelConfig(channel_scale=WIDTH, second_layer_residual=True)).second
    frames, depth = _inputs(1, 3)
    inputs = SecondLayerInputs(torch.zeros(1, 2, 16, 1, 1), torch.zeros(1, 2, 64, 1, 1), depth[:, 0], depth[:, 1:])
    with pytest.raises(ValueError, match="first_rel_vec"):
        layer.forward_sequence(inputs)


def test_the_residual_chain_passes_no_gradient_to_the_first_layers_poses():
    layer = build_pose_net(ModelConfig(channel_scale=WIDTH, second_layer_residual=True)).second
    _, depth = _inputs(1, 3)
    rel = (0.01 * torch.randn(1, 2, 6)).requires_grad_()
    hidden = torch.rand(1, 2, 16, 1, 1, requires_grad=True)
    inputs = SecondLayerInputs(hidden, torch.rand(1, 2, 64, 1, 1), depth[:, 0], depth[:, 1:], rel)
    out, _ = layer.forward_sequence(inputs)
    out["abs"].sum().backward()
    assert rel.grad is None  # the chained first-layer poses are constants to the second layer
    assert hidden.grad is not None and hidden.grad.abs().sum() > 0  # its hidden states are not


@pytest.mark.parametrize("input_gradient", [True, False])
def test_second_layer_input_gradient_decides_whether_its_outputs_train_the_encoder_and_first_layer(input_gradient):
    torch.manual_seed(0)
    net = build_pose_net(ModelConfig(channel_scale=WIDTH, second_layer_input_gradient=input_gradient))
    frames, depth = _inputs(2, 5)
    depth.requires_grad_(True)
    out = net(frames, depth)
    upstream = [*net.encoder.parameters(), *net.first.parameters(), depth]
    params = [*upstream, *net.second.parameters()]
    grads = torch.autograd.grad(out["abs_vec"].pow(2).sum(), params, allow_unused=True, retain_graph=True)
    reached = [g is not None and bool(g.abs().sum() > 0) for g in grads]
    assert all(reached[len(upstream) :])  # the second layer learns from its own outputs either way
    assert any(reached[: len(upstream)]) == input_gradient
    # the first layer's poses still train the encoder and the first layer
    rel_grads = torch.autograd.grad(out["rel_vec"].pow(2).sum(), list(net.encoder.parameters()))
    assert all(g.abs().sum() > 0 for g in rel_grads)
