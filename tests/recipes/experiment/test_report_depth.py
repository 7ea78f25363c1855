"""Single-view depth in the recipes' report: which pixels are scored for each kind of ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import recipes.experiment.report as report
from envs.sources.base import Resized
from envs.sources.kitti import KittiRaw
from envs.sources.synthetic import SyntheticSource
from ltmvo.agent import StreamingVO
from ltmvo.config import LossConfig, experiment_preset
from ltmvo.nn.vo_model import VOModel
from tests.envs.sources.test_sources_kitti import _raw_calibration, write_raw


@pytest.fixture
def agent() -> StreamingVO:
    config = experiment_preset("two_stage", "smoke")
    torch.manual_seed(0)
    return StreamingVO.from_model_and_config(VOModel.from_config(config.model), config)


def _record_crops(monkeypatch: pytest.MonkeyPatch) -> list:
    crops = []
    evaluate_depth = report.evaluate_depth

    def recording(gts, preds, **kwargs):
        crops.append(kwargs.get("crop"))
        return evaluate_depth(gts, preds, **kwargs)

    monkeypatch.setattr(report, "evaluate_depth", recording)
    return crops


def test_kitti_raw_velodyne_depth_is_scored_in_the_garg_crop(tmp_path: Path, agent, monkeypatch) -> None:
    root, _ = write_raw(tmp_path, n=2)
    velo = root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "velodyne_points" / "data"
    velo.mkdir(parents=True)
    cal = _raw_calibration()
    # a wall of points 12 m ahead of the rectified camera, inside the Garg crop of the 20x30 image
    xs, ys = np.meshgrid(np.linspace(-0.1, 0.1, 9), np.linspace(0.0, 0.05, 5))
    in_cam = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 12.0), np.ones(xs.size)], 1)
    in_velo = (np.linalg.inv(cal["rect"] @ cal["velo_cam"]) @ in_cam.T).T
    scan = np.concatenate([in_velo[:, :3], np.ones((xs.size, 1))], 1).astype(np.float32)
    for i in range(2):
        scan.tofile(velo / f"{i:010d}.bin")
    source = Resized(KittiRaw(root, "2011_09_26", 1, camera=2), 64, 64)
    crops = _record_crops(monkeypatch)
    metrics = report._depth_metrics(agent, source, LossConfig(), every=1)
    assert crops == ["garg", "garg"]  # the model's depth and the blind constant depth, on the same pixels
    assert np.isfinite(metrics["abs_rel"]) and 0.0 <= metrics["a1"] <= 1.0
    assert 0.0 <= metrics["constant_depth"]["a1"] <= 1.0


def test_synthetic_exact_depth_is_scored_over_the_whole_image(agent, monkeypatch) -> None:
    crops = _record_crops(monkeypatch)
    metrics = report._depth_metrics(agent, SyntheticSource(0, 3, 64, 64), LossConfig(), every=1)
    assert crops == [None, None] and np.isfinite(metrics["rmse"])
    # beside the model's scores, the blind one depth per image
    assert np.isfinite(metrics["constant_depth"]["abs_rel"]) and metrics["constant_depth"]["abs_rel"] > 0
