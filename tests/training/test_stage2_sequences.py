"""Stage 2 trains on the run's own cached sequences: a stray folder under the cache changes nothing."""

from __future__ import annotations

import shutil

import pytest
import torch

from envs.sources.synthetic import SyntheticSource
from ltmvo.checkpoints import load_model, save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.feature_cache import CacheError, CacheSequence, extract
from ltmvo.training.stage2 import train_stage2

QUIET = {"quiet": True, "logger": False, "steps_per_epoch": None, "max_epochs": 1}


@pytest.fixture(scope="module")
def stage1_and_cache(tmp_path_factory):
    config = experiment_preset("two_stage", "smoke")
    torch.manual_seed(0)
    model = VOModel.from_config(config.model).eval()
    root = tmp_path_factory.mktemp("run")
    src = SyntheticSource(seed=4, length=19, height=64, width=64)
    extract(model, [CacheSequence("seq", [src[i].image for i in range(19)], src.K)], root / "cache", chunk_size=12)
    return save_checkpoint(root / "stage1.pt", model, config, stage=1), root / "cache"


def _weights(path):
    return load_model(path)[0].state_dict()


def test_a_stray_cache_folder_is_not_trained_on(stage1_and_cache, tmp_path):
    stage1, cache = stage1_and_cache
    clean = _weights(train_stage2(stage1, cache, tmp_path / "clean", sequences=["seq"], **QUIET))
    stale = tmp_path / "cache"
    shutil.copytree(cache, stale)
    shutil.copytree(cache / "seq", stale / "zz-stale")  # a left-over sequence, valid on its own
    ours = _weights(train_stage2(stage1, stale, tmp_path / "ours", sequences=["seq"], **QUIET))
    assert all(torch.equal(clean[k], ours[k]) for k in clean)
    # without the names every folder is read: the stray one changes the weights
    every = _weights(train_stage2(stage1, stale, tmp_path / "every", **QUIET))
    assert any(not torch.equal(clean[k], every[k]) for k in clean)


def test_a_sequence_missing_from_the_cache_is_named(stage1_and_cache, tmp_path):
    stage1, cache = stage1_and_cache
    with pytest.raises(CacheError, match="no cached sequence other"):
        train_stage2(stage1, cache, tmp_path / "run", sequences=["seq", "other"], **QUIET)


def test_a_resumed_stage2_verifies_the_cache_first(stage1_and_cache, tmp_path):
    from recipes.experiment.cli import TrainerOptions
    from recipes.experiment.pipeline import run_stage2

    stage1, cache = stage1_and_cache
    damaged = tmp_path / "cache"
    shutil.copytree(cache, damaged)
    chunk = sorted((damaged / "seq").glob("c00000.first_hidden.npy"))[0]
    data = bytearray(chunk.read_bytes())
    data[-1] ^= 0xFF  # one bit pattern of the last value: the file's sha256 no longer matches
    chunk.write_bytes(bytes(data))
    config = experiment_preset("two_stage", "smoke")
    with pytest.raises(CacheError, match="c00000.first_hidden.npy"):
        run_stage2(
            stage1, damaged, config, tmp_path / "run", TrainerOptions(quiet=True), sequences=["seq"], resume=True
        )
    assert not (tmp_path / "run" / "stage2").exists()  # refused before any training


def test_a_resumed_finished_stage2_is_kept_only_for_its_own_stage1(stage1_and_cache, tmp_path):
    from recipes.experiment.cli import TrainerOptions
    from recipes.experiment.pipeline import run_stage2

    stage1, cache = stage1_and_cache
    config = experiment_preset("two_stage", "smoke")
    finished = train_stage2(stage1, cache, tmp_path / "run" / "stage2", sequences=["seq"], **QUIET)
    written = finished.read_bytes()
    options = TrainerOptions(quiet=True)
    kept = run_stage2(stage1, cache, config, tmp_path / "run", options, sequences=["seq"], resume=True)
    assert kept == finished and kept.read_bytes() == written
    # from other stage-1 weights the finished stage 2 is not this run's: it trains again, and
    # this cache, made by the first model, is refused for the other
    torch.manual_seed(1)
    other = save_checkpoint(tmp_path / "other.pt", VOModel.from_config(config.model).eval(), config, stage=1)
    with pytest.raises(CacheError, match="does not match this model"):
        run_stage2(other, cache, config, tmp_path / "run", options, sequences=["seq"], resume=True)
    assert finished.read_bytes() == written
