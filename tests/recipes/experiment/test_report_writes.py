"""The report is written safely: a failed plot keeps the earlier one, an evaluation is swapped in whole."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from matplotlib.figure import Figure

import recipes.experiment.report as report


def _log(folder: Path, steps: int) -> Path:
    path = folder / "logs" / "version_0" / "metrics.csv"
    path.parent.mkdir(parents=True)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "train/total"])
        writer.writerows([i, 1.0 / (i + 1)] for i in range(steps))
    return folder


def test_losses_plot_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    stages = {"stage 1": _log(tmp_path / "stage1", 10)}
    path = report.plot_losses(tmp_path, stages)
    first = path.read_bytes()
    assert first.startswith(b"\x89PNG\r\n\x1a\n")

    def broken(self, handle, **kwargs):
        handle.write(b"\x89PNG half a plot")
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(OSError, match="disk full"):
        report.plot_losses(tmp_path, stages)
    assert path.read_bytes() == first
    assert [p.name for p in path.parent.iterdir()] == ["losses.png"]  # no temporary file left


def test_an_evaluation_is_swapped_in_whole_by_rank_0_and_left_alone_by_the_others(tmp_path, monkeypatch):
    from recipes.experiment import pipeline

    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "09.png").write_bytes(b"old plot")
    (tmp_path / "metrics.json").write_text("old")

    def fake_report(out, results, *, primary):
        (out / "trajectories").mkdir()
        (out / "trajectories" / f"{primary}.txt").write_text("new")
        (out / "metrics.json").write_text("new")

    monkeypatch.setattr(pipeline, "write_report", fake_report)
    monkeypatch.setattr(pipeline, "is_global_zero", lambda: False)  # another rank: nothing to write
    pipeline.write_evaluation(tmp_path, [], primary="two_stage")
    assert (tmp_path / "metrics.json").read_text() == "old" and (tmp_path / "plots" / "09.png").is_file()
    monkeypatch.setattr(pipeline, "is_global_zero", lambda: True)
    pipeline.write_evaluation(tmp_path, [], primary="two_stage")
    assert (tmp_path / "metrics.json").read_text() == "new" and not (tmp_path / "plots").exists()
    assert (tmp_path / "trajectories" / "two_stage.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "trajectories"]
