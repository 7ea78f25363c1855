"""Progress output: Lightning's bar on stderr, one bar over frames (frames/s, on stderr) for the
streaming validation, the feature cache and the evaluation, none with quiet; a recipe's stdout
holds its results table and nothing else."""

from __future__ import annotations

import io
import re
from dataclasses import replace

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch.utils.data import DataLoader
from tqdm import tqdm

import envs.validation as validation_module
from envs.evaluate import frame_bar
from envs.snippets import SnippetDataset
from envs.sources.synthetic import SyntheticSource
from envs.validation import StreamingValidation
from ltmvo.checkpoints import save_checkpoint
from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.stage1 import Stage1System
from ltmvo.training.trainer import build_trainer
from recipes.experiment import pipeline
from recipes.experiment.cli import TrainerOptions
from recipes.experiment.report import evaluate_geometric, evaluate_model

#: What a tqdm bar leaves in a stream: carriage returns, a rate, block characters.
BAR_MARKS = ("\r", "it/s", "frame/s", "s/it", "s/frame", "█")


def _bar_counts(text: str, desc: str) -> list[tuple[int, int]]:
    """The ``n/total`` of every rendering of the bar named ``desc`` in ``text``."""
    return [(int(n), int(total)) for n, total in re.findall(re.escape(desc) + r":[^\r\n]*?\| (\d+)/(\d+) \[", text)]


def _config(variant: str = "baseline"):
    config = experiment_preset(variant, "smoke")
    return replace(config, data=replace(config.data, snippet_length=3, batch_size=1, height=64, width=64))


def _sources(*lengths: int) -> list[SyntheticSource]:
    return [SyntheticSource(seed=seed, length=n, height=64, width=64) for seed, n in enumerate(lengths)]


@pytest.mark.parametrize("quiet", [False, True])
def test_training_bar_and_validation_bar_go_to_stderr_and_not_with_quiet(tmp_path, capfd, monkeypatch, quiet):
    bars = []

    def recorded(*args, **kwargs):
        bars.append(frame_bar(*args, **kwargs))
        return bars[-1]

    monkeypatch.setattr(validation_module, "frame_bar", recorded)
    config = _config()
    torch.manual_seed(0)
    model = VOModel.from_config(config.model)
    (train,) = _sources(5)
    held_out = _sources(6, 7)
    loader = DataLoader(SnippetDataset([train], 3, step=2), batch_size=1, shuffle=False)
    validation = StreamingValidation(held_out, on="train", lengths=(1.0,))
    trainer = build_trainer(config, tmp_path, max_steps=1, quiet=quiet, logger=False, callbacks=[validation])
    trainer.fit(Stage1System(model, config), train_dataloaders=loader)
    out, err = capfd.readouterr()
    assert not any(mark in out for mark in BAR_MARKS), out
    assert set(validation.results) == {s.name for s in held_out}
    if quiet:
        assert "frame/s" not in err and "Epoch 0" not in err
        return
    assert "Epoch 0" in err and "it/s" in err
    counts = _bar_counts(err, "val: streaming")
    assert counts and {total for _, total in counts} == {13}  # one bar over both sequences' frames
    assert "frame/s" in err
    # the bar leaves no line when done (the epoch's line stays the training bar's): it ended at 13
    assert [(bar.n, bar.total) for bar in bars] == [(13, 13)]


@pytest.mark.parametrize("quiet", [False, True])
def test_evaluation_shows_one_bar_over_all_frames(tmp_path, capsys, quiet):
    config = _config()
    save_checkpoint(tmp_path / "model.pt", VOModel.from_config(config.model), config, stage=1)
    sources = _sources(5, 6)
    results = evaluate_model(tmp_path / "model.pt", sources, "baseline", quiet=quiet)
    results += evaluate_geometric(sources, quiet=quiet)
    out, err = capsys.readouterr()
    assert [r.method for r in results] == ["baseline"] * 2 + ["geometric_baseline"] * 2
    assert not any(mark in out for mark in BAR_MARKS)
    if quiet:
        assert err == ""
        return
    for desc in ("evaluate baseline", "evaluate geometric baseline"):
        counts = _bar_counts(err, desc)
        assert counts and {total for _, total in counts} == {11}, desc
        assert counts[-1] == (11, 11)
    assert "frame/s" in err


@pytest.mark.parametrize("quiet", [False, True])
def test_feature_cache_shows_one_bar_over_the_frames_of_all_sequences(tmp_path, capsys, quiet):
    config = _config("two_stage")
    save_checkpoint(tmp_path / "stage1.pt", VOModel.from_config(config.model), config, stage=1)
    sources = _sources(7, 9)
    cache = pipeline.run_feature_cache(tmp_path / "stage1.pt", config, sources, tmp_path, TrainerOptions(quiet=quiet))
    assert sorted(p.name for p in cache.iterdir() if p.is_dir()) == sorted(s.name for s in sources)
    out, err = capsys.readouterr()
    assert not any(mark in out for mark in BAR_MARKS)
    if quiet:
        assert "feature cache" not in err
        return
    counts = _bar_counts(err, "feature cache")
    assert counts and {total for _, total in counts} == {16}  # not restarted per sequence
    assert counts[-1] == (16, 16) and "frame/s" in err


@given(frames=st.lists(st.integers(1, 200), min_size=1, max_size=4))
def test_the_cache_bar_counts_each_chunks_frames(frames):
    """Chunk k of n frames holds frames k * 60 .. min((k + 1) * 60, n) - 1: the bar ends at the sum."""
    names = {f"s{i}": n for i, n in enumerate(frames)}
    with tqdm(total=sum(frames), file=io.StringIO()) as bar:
        progress = pipeline._chunk_progress(bar, names)
        for name, n in names.items():
            count = -(-n // pipeline.CACHE_CHUNK)
            for k in range(count):
                before = bar.n
                progress(name, k, count)
                assert bar.n - before == min((k + 1) * pipeline.CACHE_CHUNK, n) - k * pipeline.CACHE_CHUNK
        assert bar.n == sum(frames)


def test_a_smoke_recipe_prints_only_its_table_on_stdout(smoke_baseline):
    """``python recipes/baseline.py --preset smoke > table.txt`` leaves the table in the file."""
    proc = smoke_baseline.proc
    assert not any(mark in proc.stdout for mark in BAR_MARKS), proc.stdout
    table = [line for line in proc.stdout.splitlines() if line.startswith("|")]
    assert table[0].startswith("| Method |") and any(line.startswith("| baseline |") for line in table)
    for desc in ("val: streaming", "evaluate baseline", "evaluate geometric baseline"):
        assert _bar_counts(proc.stderr, desc), desc
    assert "Epoch 0" in proc.stderr and "frame/s" in proc.stderr
