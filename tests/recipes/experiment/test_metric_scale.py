"""recipes.experiment.metric_scale: predict's --camera-height, the road searched in the source's own
frames with the road's normal from the model's depth."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.sources import Resized, SyntheticSource
from envs.sources.synthetic.path import CAMERA_HEIGHT
from ltmvo.checkpoints import load_model
from ltmvo.evaluation.trajectory import relative_poses
from ltmvo.geometry import se3_numpy
from ltmvo.geometry.ground_plane import GroundFit
from ltmvo.shipped import shipped_checkpoint
from recipes.experiment import metric_scale
from recipes.experiment.metric_scale import ROAD_MAX_HEIGHT, RoadStream, road_size
from recipes.experiment.predict import frame_disparity


def test_the_road_frames_are_the_sources_halved_to_at_most_256_rows():
    assert road_size((376, 1241)) == (188, 620)
    assert road_size((192, 640)) == (192, 640)
    assert road_size((1080, 1920)) == (135, 240)
    assert all(road_size((h, 2 * h))[0] <= ROAD_MAX_HEIGHT for h in (257, 512, 2000))


def test_a_known_scale_comes_back_with_the_models_road_normal():
    """A synthetic drive rendered at 192x640 and streamed at 64x128, its exact poses in an
    arbitrary unit: the shipped model's depth gives a road normal near the camera's down axis
    (the drive pitches the camera by under a degree), and the steps come back in metres."""
    native = SyntheticSource(seed=5, length=12, height=192, width=640)
    streamed = Resized(native, 64, 128)
    model, config = load_model(shipped_checkpoint())
    road = RoadStream(streamed, CAMERA_HEIGHT, (config.loss.min_depth, config.loss.max_depth))
    disparity = [frame_disparity(model.eval(), streamed.image(i), torch.device("cpu")) for i in range(len(native))]
    assert road.source is native  # 192 rows: searched at the rendered size
    unit, steps = 0.05, relative_poses(native.poses)
    road.reset(0, disparity[0])
    assert road.road_normal is not None
    metric = []
    for t in range(1, len(native)):
        pose = se3_numpy.to_vec(steps[t - 1]) * np.array([1, 1, 1, unit, unit, unit])
        metric.append(road.step(t, disparity[t], pose))
    normal = road.road_normal
    assert math.degrees(math.acos(float(normal[1]))) < 2.0, normal
    ratios = np.linalg.norm(np.stack(metric)[:, 3:], axis=1) / np.linalg.norm(steps[:, :3, 3], axis=1)
    assert np.median(ratios) == pytest.approx(1.0, abs=0.05), ratios
    assert road.metres_per_unit * unit == pytest.approx(1.0, abs=0.05)
    assert len(road.normals) == len(native) and "deg pitch" in road.describe(native.name)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.one_of(st.none(), st.tuples(*[st.floats(-0.3, 0.3), st.floats(0.8, 1.0), st.floats(-0.3, 0.3)])),
        min_size=1,
        max_size=25,
    )
)
def test_the_road_normal_is_the_median_of_the_normals_found_so_far(planes):
    """Each observed frame's plane (None: no plane found) enters the running median; after every
    frame the normal is numpy's per-component median of the found ones, normalised."""
    fits = iter(
        GroundFit(math.nan, torch.full((3,), math.nan, dtype=torch.float64), 0.0)
        if plane is None
        else GroundFit(1.0, torch.tensor(plane, dtype=torch.float64), 1.0)
        for plane in planes
    )
    road = RoadStream(SyntheticSource(seed=1, length=3, height=32, width=64), 1.65, (0.1, 100.0))
    disparity = torch.full((1, 1, 32, 64), 0.5)
    found = []
    for plane in planes:
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(metric_scale, "fit_ground_plane", lambda depth, K: next(fits))
            road.observe(disparity)
        if plane is not None:
            found.append(plane)
        if not found:
            assert road.road_normal is None
            continue
        median = np.median(np.array(found), axis=0)
        np.testing.assert_allclose(road.road_normal, median / np.linalg.norm(median), rtol=1e-12)
    assert len(road.normals) == len(planes)
