"""score_trajectory: its keys and NaN policy, and the four outputs that carry its scores unchanged."""

from __future__ import annotations

import copy
import json
import math
import pickle

import numpy as np
import pytest
import pytorch_lightning as pl
import torch

import envs.vo_sequence
from envs.evaluate import evaluate_agent
from envs.snippets import SnippetDataset
from envs.sources.synthetic import SyntheticSource
from envs.validation import METRIC_KEYS, StreamingValidation
from envs.vo_sequence import VOSequenceEnv
from ltmvo.agent import StreamingVO
from ltmvo.config import experiment_preset
from ltmvo.evaluation.__main__ import main
from ltmvo.evaluation.blind import STRAIGHT_LINE, straight_line
from ltmvo.evaluation.correlation import motion_correlation
from ltmvo.evaluation.metrics import KITTI_LENGTHS, ate, kitti_relative_errors, snippet_ate
from ltmvo.evaluation.scoring import SCORE_KEYS, relative_error_lengths, score_trajectory, scores_to_json
from ltmvo.evaluation.trajectory import read_trajectory, write_trajectory
from ltmvo.nn.vo_model import VOModel
from recipes.experiment.report import _score, write_report
from tests.envs.test_validation_callback import Recording


@pytest.fixture(scope="module")
def kitti00(shared_data):
    folder = shared_data / "trajectories"
    return read_trajectory(folder / "KITTI_00_gt.txt")[0], read_trajectory(folder / "KITTI_00_ORB.txt")[0]


def test_scores_on_kitti00_are_the_metrics_of_their_definitions(kitti00):
    gt, est = kitti00
    scores = score_trajectory(gt, est)
    assert tuple(scores) == SCORE_KEYS
    relative = kitti_relative_errors(gt, est, align="sim3")
    assert scores["ate_m"] == ate(gt, est, align="sim3")
    assert scores["t_rel_percent"] == relative.translation_percent
    assert scores["r_rel_deg_per_m"] == relative.rotation_deg_per_m
    assert scores["num_segments"] == relative.num_segments > 0
    assert scores["lengths_m"] == list(KITTI_LENGTHS) and scores["align"] == "sim3" and scores["num_poses"] == 4541
    assert (scores["snippet_ate"], scores["snippet_ate_std"]) == snippet_ate(gt, est, n=5)
    correlation = motion_correlation(gt, est)
    assert scores["motion_correlation"] == {"rotation": correlation.rotation, "translation": correlation.translation}
    assert scores["still_camera_ate_m"] > 10 * scores["ate_m"]  # a fair estimate beats a camera that stays put
    se3 = score_trajectory(gt, est, align="se3", lengths=(100.0, 200.0), step=5)
    assert se3["ate_m"] == ate(gt, est, align="se3") and se3["lengths_m"] == [100.0, 200.0]
    assert se3["num_segments"] == kitti_relative_errors(gt, est, lengths=(100, 200), step=5).num_segments


def test_auto_lengths_are_kitti_past_100_m_and_a_share_of_shorter_paths(kitti00):
    gt, _ = kitti00
    assert relative_error_lengths(gt) == tuple(float(v) for v in KITTI_LENGTHS)
    short = gt[:40]  # about 40 m of KITTI 00
    path = score_trajectory(short, short)["path_length_m"]
    assert 10 < path < 100
    expected = tuple(round(path * k / 10, 3) for k in range(1, 9))
    assert relative_error_lengths(short) == expected
    scores = score_trajectory(short, short)
    assert scores["lengths_m"] == list(expected) and scores["num_segments"] > 0
    assert scores["t_rel_percent"] == pytest.approx(0.0, abs=1e-9)
    assert relative_error_lengths(np.tile(np.eye(4), (5, 1, 1))) == ()  # a camera that never moves


def test_nan_policy():
    gt = np.tile(np.eye(4), (30, 1, 1))
    gt[:, 2, 3] = np.arange(30.0)  # 29 m ahead, on a bend
    gt[:, 0, 3] = 0.01 * np.arange(30.0) ** 2
    still = score_trajectory(gt, np.tile(np.eye(4), (30, 1, 1)))
    assert tuple(still) == SCORE_KEYS
    assert math.isnan(still["ate_m"]) and math.isnan(still["t_rel_percent"]) and math.isnan(still["r_rel_deg_per_m"])
    assert still["num_segments"] == 0 and 29.0 < still["path_length_m"] < 31.0
    assert still["still_camera_ate_m"] > 0 and still["num_poses"] == 30
    skipped = score_trajectory(gt, gt, lengths=None)
    assert skipped["ate_m"] < 1e-9 and skipped["lengths_m"] == [] and math.isnan(skipped["t_rel_percent"])
    none = score_trajectory(gt, gt, lengths=(100.0,))  # no 100 m segment on 29 m
    assert none["num_segments"] == 0 and math.isnan(none["t_rel_percent"]) and none["lengths_m"] == [100.0]
    tiny = score_trajectory(gt[:3], gt[:3])
    assert math.isnan(tiny["snippet_ate"]) and math.isnan(tiny["snippet_ate_std"])
    pair = score_trajectory(gt[:2], gt[:2])
    assert math.isnan(pair["motion_correlation"]["rotation"]) and math.isnan(pair["motion_correlation"]["translation"])
    assert json.loads(json.dumps(scores_to_json(still)))["ate_m"] is None
    with pytest.raises(ValueError, match="lengths"):
        score_trajectory(gt, gt, lengths="kitti")


# ---------------------------------------------------------------------------------------------
# the four outputs


class Holder(pl.LightningModule):
    def __init__(self, model: VOModel) -> None:
        super().__init__()
        self.model = model


def _without_extras(entry: dict, extras: tuple[str, ...]) -> dict:
    return {k: v for k, v in entry.items() if k not in extras}


def test_env_evaluate_agent_validation_report_and_cli_carry_the_same_scores(tmp_path):
    source = SyntheticSource(seed=0, length=12, height=64, width=96)
    torch.manual_seed(0)
    model = VOModel.from_config(experiment_preset("two_layer", "smoke").model).eval()
    agent = Recording(StreamingVO(model, snippet_length=7))
    trajectory, gt, metrics = evaluate_agent(agent, source)
    scores = score_trajectory(gt, trajectory)
    expected = scores_to_json(scores)
    assert math.isfinite(scores["t_rel_percent"]) and scores["num_segments"] > 0  # the non-NaN path is compared

    # 1. evaluate_agent (what the validation callback and the report's evaluation run): the scores + mean_reward
    assert scores_to_json(_without_extras(metrics, ("mean_reward",))) == expected

    # 2. the env's info["metrics"], replaying the same actions
    env = VOSequenceEnv(source)
    env.reset()
    terminated, info = False, {}
    for action in [np.zeros(6, np.float32), *agent.actions]:
        _, _, terminated, _, info = env.step(action)
    assert terminated
    np.testing.assert_array_equal(info["trajectory"], trajectory)
    assert scores_to_json(dict(info["metrics"])) == expected

    # 3. the validation callback: its results per sequence and the keys it logs
    callback = StreamingValidation([source])
    results = callback.run_sequences(Holder(model))
    assert list(_without_extras(results[source.name], ("mean_reward",))) == list(SCORE_KEYS)
    for key in SCORE_KEYS:
        got, want = results[source.name][key], scores[key]
        assert got == (pytest.approx(want, rel=1e-9, nan_ok=True) if isinstance(want, float) else want)
    logged = callback.summarise(results)
    assert set(METRIC_KEYS) <= set(SCORE_KEYS)
    assert {f"val/{key}" for key in METRIC_KEYS} <= set(logged)
    assert logged["val/ate_m"] == pytest.approx(scores["ate_m"], rel=1e-9)

    # 4. the report: scored afresh (the geometric baseline's path) or taken from evaluate_agent, and metrics.json
    fresh = _score("model", source, trajectory, gt)
    reused = _score("model", source, trajectory, gt, metrics)
    assert scores_to_json(fresh.metrics) == scores_to_json(reused.metrics) == expected
    written = write_report(tmp_path / "run", [reused], primary="model")
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk == written
    line = on_disk[source.name].pop(STRAIGHT_LINE)  # the blind estimate beside the model's scores
    assert on_disk[source.name] == expected and set(line) == set(SCORE_KEYS)
    assert line == scores_to_json(score_trajectory(gt, straight_line(gt)))

    # 5. python -m ltmvo.evaluation --json, on the two trajectories written to files
    gt_path = write_trajectory(tmp_path / "gt.txt", gt)
    est_path = write_trajectory(tmp_path / "est.txt", trajectory)
    assert main([str(gt_path), str(est_path), "--names", "model", "--json", str(tmp_path / "cli.json")]) == 0
    entry = json.loads((tmp_path / "cli.json").read_text())["gt"]["model"]
    assert _without_extras(entry, ("ape", "rpe", "sync")) == expected


# ---------------------------------------------------------------------------------------------
# the env scores only when its metrics are read


@pytest.fixture
def scorer_calls(monkeypatch):
    calls = []
    real = envs.vo_sequence.score_trajectory

    def spy(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(envs.vo_sequence, "score_trajectory", spy)
    return calls


def test_training_snippets_drawn_through_the_env_cost_no_scoring(scorer_calls):
    source = SyntheticSource(seed=0, length=20, height=16, width=48)
    snippets = SnippetDataset([source], snippet_length=5)
    for index in range(len(snippets)):
        sample = snippets[index]
        assert sample["frames"].shape == (5, 3, 16, 48) and bool(sample["has_pose"])
    assert scorer_calls == []


def test_the_env_scores_once_when_the_metrics_are_read(scorer_calls):
    env = VOSequenceEnv(SyntheticSource(seed=0, length=30, height=16, width=48))
    env.reset()
    terminated, info = False, {}
    while not terminated:
        _, _, terminated, _, info = env.step(np.array([0.0, 0.01, 0.0, 0.0, 0.0, -1.0], np.float32))
    assert "metrics" in info and scorer_calls == []
    ate_m = info["metrics"]["ate_m"]
    assert len(scorer_calls) == 1 and math.isfinite(ate_m)
    assert info["metrics"]["ate_m"] == ate_m and set(info["metrics"]) == set(SCORE_KEYS)
    assert len(scorer_calls) == 1  # computed once, then kept
    plain = scores_to_json(dict(info["metrics"]))
    for copied in (pickle.loads(pickle.dumps(info["metrics"])), copy.deepcopy(info["metrics"])):
        assert type(copied) is dict and scores_to_json(copied) == plain
