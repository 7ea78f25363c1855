"""The synthetic source's variation (domain randomisation): camera response, lens, window grids."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.sources.synthetic import SyntheticSource, kitti_like_intrinsics
from envs.sources.synthetic.camera import CameraResponse
from envs.sources.synthetic.kernels_shade import _box_filtered_pulse
from envs.sources.synthetic.scene import BOX_COLUMNS

C = {name: i for i, name in enumerate(BOX_COLUMNS)}


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(0.0, 30.0),
    duty=st.floats(0.1, 0.9),
    footprint=st.floats(1e-3, 8.0),
)
def test_the_window_grid_is_the_box_filtered_pulse_train(x: float, duty: float, footprint: float) -> None:
    f32 = np.float32
    value = float(_box_filtered_pulse(f32(x), f32(footprint), f32(duty)))
    # The exact mean of the 0/1 pulse train over [x - footprint / 2, x + footprint / 2], sampled densely.
    samples = x + footprint * (np.arange(20001) / 20000.0 - 0.5)
    expected = float(np.mean((samples - np.floor(samples)) < duty))
    assert 0.0 <= value <= 1.0 + 1e-6
    assert value == pytest.approx(expected, abs=2e-3 + 2e-4 / footprint)


def test_whole_periods_average_to_the_duty() -> None:
    f32 = np.float32
    for periods in (1.0, 2.0, 5.0):
        assert float(_box_filtered_pulse(f32(3.37), f32(periods), f32(0.4))) == pytest.approx(0.4, abs=1e-5)


def test_only_a_varied_street_has_windows_and_only_on_buildings() -> None:
    plain = SyntheticSource(seed=4, length=200, height=32, width=96)
    varied = SyntheticSource(seed=4, length=200, height=32, width=96, varied=True)
    cells = range(0, 12)
    boxes_plain = np.concatenate([plain.scene.cell(c) for c in cells])
    boxes_varied = np.concatenate([varied.scene.cell(c) for c in cells])
    assert np.all(boxes_plain[:, C["window_dark"]] == 0.0)
    # the same boxes where they stand; only their look changes
    np.testing.assert_array_equal(boxes_plain[:, : C["r"]], boxes_varied[:, : C["r"]])
    windowed = boxes_varied[:, C["window_dark"]] > 0.0
    assert windowed.mean() > 0.2
    tall = boxes_varied[windowed, C["ybot"]] - boxes_varied[windowed, C["ytop"]]
    assert np.all(tall > 4.0)
    # whole periods per 512-texel tile, so that the grid survives the texture's wrap
    periods = boxes_varied[windowed][:, [C["window_u"], C["window_v"]]] * 512
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-9)


def test_a_varied_sequence_keeps_its_path_and_varies_its_look_and_lens() -> None:
    plain = SyntheticSource(seed=2, length=30, height=64, width=128)
    varied = SyntheticSource(seed=2, length=30, height=64, width=128, varied=True)
    again = SyntheticSource(seed=2, length=30, height=64, width=128, varied=True)
    np.testing.assert_array_equal(varied.poses, plain.poses)
    assert varied.name == "synthetic-002-varied" and plain.name == "synthetic-002"
    np.testing.assert_array_equal(varied.image(7), again.image(7))
    assert not np.array_equal(varied.image(7), plain.image(7))
    K0, K = kitti_like_intrinsics(64, 128), varied.K
    assert 0.85 <= K[0, 0] / K0[0, 0] <= 1.15 and K[0, 0] / K0[0, 0] == pytest.approx(K[1, 1] / K0[1, 1])
    assert abs(K[0, 2] - K0[0, 2]) <= 0.03 * 128 and abs(K[1, 2] - K0[1, 2]) <= 0.05 * 64
    # the depth follows the lens: the same exact camera z through the varied rays
    assert varied.depth(7).shape == (64, 128) and np.all(varied.depth(7) > 0)


def test_the_camera_response_is_drawn_per_sequence_and_its_noise_per_frame() -> None:
    responses = [CameraResponse.sample(seed) for seed in range(40)]
    assert responses[5] == CameraResponse.sample(5)
    assert 5 < sum(r.grey for r in responses) < 35
    for r in responses:
        assert 1.0 <= r.contrast <= 2.0 and 0.75 <= r.gain <= 1.5 and 0.7 <= r.gamma <= 1.3
        assert 0.0 <= r.vignetting <= 0.35 and 0.0 <= r.noise <= 3.0
    image = np.random.default_rng(0).integers(0, 256, (16, 24, 3), dtype=np.uint8)
    grey = next(r for r in responses if r.grey and r.noise > 0.5)
    out = grey.apply(image, 3)
    assert out.dtype == np.uint8 and out.shape == image.shape
    assert np.array_equal(out[..., 0], out[..., 1]) and np.array_equal(out[..., 1], out[..., 2])
    np.testing.assert_array_equal(out, grey.apply(image, 3))
    assert not np.array_equal(out, grey.apply(image, 4))


def test_vignetting_darkens_the_corners_and_keeps_the_centre() -> None:
    flat = np.full((33, 99, 3), 120, np.uint8)
    response = CameraResponse(grey=False, contrast=1.0, gain=1.0, gamma=1.0, vignetting=0.3, noise=0.0, seed=0)
    out = response.apply(flat, 0).astype(float)
    assert out[16, 49, 0] == 120.0
    assert out[0, 0, 0] == pytest.approx(120 * 0.7, abs=1.0)
    assert out[0, 0, 0] < out[16, 20, 0] < out[16, 49, 0]
