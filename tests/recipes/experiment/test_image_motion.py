"""recipes.experiment.image_motion: the stride chosen from the input's image motion."""

from __future__ import annotations

import numpy as np
import pytest

from envs.sources import Strided
from envs.sources.synthetic import SyntheticSource
from recipes.experiment.image_motion import MAX_STRIDE, choose_stride, image_motion


@pytest.fixture(scope="module")
def drive() -> SyntheticSource:
    return SyntheticSource(seed=3, length=60, height=64, width=128)


class _Still(SyntheticSource):
    """A parked car: every frame is the first."""

    def _read_image(self, index: int) -> np.ndarray:
        return super()._read_image(0)


def test_image_motion_grows_with_the_stride(drive):
    medians = [float(np.median(image_motion(drive, stride))) for stride in (1, 2, 4)]
    assert medians[0] > 0.5 and medians[0] < medians[1] < medians[2]


def test_a_still_camera_gets_the_largest_stride():
    still = _Still(seed=3, length=30, height=64, width=128)
    assert np.allclose(image_motion(still, 2), 0.0, atol=0.05)
    assert choose_stride(still, reference_px=1.0).stride == MAX_STRIDE


def test_a_fast_input_gets_every_frame_and_the_measurements_say_why(drive):
    fast = Strided(drive, 6)  # six times the motion of the drive between two frames
    choice = choose_stride(fast, reference_px=float(np.percentile(image_motion(drive, 1), 10)))
    assert choice.stride == 1
    assert list(choice.input_px) == [1] and choice.input_px[1] > choice.reference_px
    assert "stride 1 (" in choice.describe()


def test_the_stride_stops_where_the_motion_exceeds_the_reference(drive):
    reference = float(np.percentile(image_motion(drive, 3), 90))
    choice = choose_stride(drive, reference)
    assert all(choice.input_px[s] <= reference for s in range(1, choice.stride + 1))
    assert choice.stride == MAX_STRIDE or choice.input_px[choice.stride + 1] > reference


def test_a_clip_shorter_than_the_stride_has_no_pairs(drive):
    assert image_motion(drive[:3], 3).size == 0
    with pytest.raises(ValueError, match="stride"):
        image_motion(drive, 0)
