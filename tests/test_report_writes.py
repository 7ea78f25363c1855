"""The report's training curves are written atomically: a failed write keeps the earlier plot."""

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
