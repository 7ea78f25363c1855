"""The CSV log of a run: Lightning's ``CSVLogger`` written atomically, continued by a resumed run.

:class:`RunLog` writes ``logs/version_<k>/metrics.csv`` and ``hparams.yaml`` through
:func:`ltmvo.files.atomic_write`, so a kill never leaves a half-written log, and keeps the rows an
earlier process of the same version wrote (Lightning's writer deletes them).
:class:`ContinueLog`, a callback :func:`~ltmvo.training.trainer.build_trainer` adds, stores the
log's version in every checkpoint, flushes the log whenever a checkpoint is written, and, when a
run resumes from a checkpoint taken after global step g, makes the log continue that version and
drops its rows of steps >= g (what the interrupted process logged after the checkpoint, and the
resumed run logs again). Row ``step`` s is the s-th training batch (0-based); epoch-level rows carry
the epoch's last step.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

import pytorch_lightning as pl
import yaml
from pytorch_lightning.callbacks import Callback
from pytorch_lightning.loggers import CSVLogger
from pytorch_lightning.loggers.csv_logs import ExperimentWriter
from pytorch_lightning.loggers.logger import rank_zero_experiment

from ltmvo.files import atomic_write

__all__ = ["ContinueLog", "RunLog", "read_rows"]

METRICS_FILE = "metrics.csv"


class _HparamsDumper(yaml.SafeDumper):
    """YAML of plain values; mappings and sequences of other types as plain ones, anything else as its repr."""


def _represent_other(dumper: yaml.SafeDumper, value: Any) -> yaml.Node:
    if isinstance(value, dict):
        return dumper.represent_dict(dict(value))
    if isinstance(value, (list, tuple)):
        return dumper.represent_list(list(value))
    return dumper.represent_str(repr(value))


_HparamsDumper.add_multi_representer(object, _represent_other)


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The rows of a ``metrics.csv`` (empty cells as ``""``); no file: no rows."""
    path = Path(path)
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _step(row: dict[str, Any]) -> float:
    try:
        return float(row.get("step", "nan"))
    except (TypeError, ValueError):
        return math.nan


class _AtomicWriter(ExperimentWriter):
    """Lightning's experiment writer, rewriting the whole file atomically at every save."""

    def __init__(self, log_dir: str) -> None:
        # not super().__init__: Lightning's deletes an existing metrics.csv, which a resume continues
        self.metrics: list[dict[str, Any]] = []
        self.metrics_keys: list[str] = []
        self.hparams: dict[str, Any] = {}
        self.log_dir = log_dir
        self.metrics_file_path = os.path.join(log_dir, METRICS_FILE)
        os.makedirs(log_dir, exist_ok=True)

    def log_hparams(self, params: dict[str, Any]) -> None:
        self.hparams.update(params)
        text = yaml.dump(self.hparams, Dumper=_HparamsDumper, sort_keys=False, default_flow_style=None)
        atomic_write(os.path.join(self.log_dir, self.NAME_HPARAMS_FILE), text)

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        keys = sorted({key for row in rows for key in row})
        buffer = io.StringIO(newline="")
        writer = csv.DictWriter(buffer, fieldnames=keys, restval="")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(self.metrics_file_path, buffer.getvalue())

    def save(self) -> None:
        if self.metrics:
            self._rewrite(read_rows(self.metrics_file_path) + self.metrics)
            self.metrics = []

    def drop_from(self, step: int) -> int:
        """Drop the rows (on disk and buffered) of steps >= ``step``; returns how many were dropped."""
        rows = read_rows(self.metrics_file_path)
        kept = [row for row in rows if _step(row) < step]
        self.metrics = [row for row in self.metrics if _step(row) < step]
        if len(kept) != len(rows):
            self._rewrite(kept)
        return len(rows) - len(kept)


class RunLog(CSVLogger):
    """``CSVLogger`` into ``save_dir/name/version_<k>`` whose files are written atomically.

    Args:
        save_dir: the run directory.
        name: the log folder's name.
        flush_logs_every_n_steps: rows are written to disk this often (and at every checkpoint, see
            :class:`ContinueLog`, and at the end).
    """

    def __init__(self, save_dir: str | os.PathLike[str], name: str = "logs", flush_logs_every_n_steps: int = 100):
        super().__init__(save_dir=save_dir, name=name, flush_logs_every_n_steps=flush_logs_every_n_steps)

    @property
    @rank_zero_experiment
    def experiment(self) -> _AtomicWriter:
        if self._experiment is None:
            self._experiment = _AtomicWriter(self.log_dir)
        return self._experiment

    def continue_version(self, version: int | str, step: int) -> None:
        """Write into ``version`` from now on, without its rows of steps >= ``step``.

        The folder this logger had made for a new version is removed if nothing was written into it.
        """
        if version != self.version:
            if self._experiment is not None:
                fresh = Path(self._experiment.log_dir)
                if fresh.is_dir() and not any(fresh.iterdir()):
                    fresh.rmdir()
                self._experiment = None
            self._version = version
        self.experiment.drop_from(step)


class ContinueLog(Callback):
    """Keeps a resumed run's :class:`RunLog` rows in one file, without rows of steps it repeats.

    Stores the log's version in the checkpoint (the callback state ``{"log_version": ...}``),
    flushes every :class:`RunLog` when a checkpoint is written, and on resume continues the stored
    version from the checkpoint's global step.
    """

    def __init__(self) -> None:
        self.version: int | str | None = None
        self._resume_version: int | str | None = None
        self._resume_step = 0

    @staticmethod
    def _logs(trainer: pl.Trainer) -> list[RunLog]:
        return [logger for logger in trainer.loggers if isinstance(logger, RunLog)]

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        logs = self._logs(trainer)
        self.version = logs[0].version if logs else None

    def state_dict(self) -> dict[str, Any]:
        return {"log_version": self.version}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._resume_version = state_dict.get("log_version")

    def on_load_checkpoint(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict[str, Any]
    ) -> None:
        self._resume_step = int(checkpoint.get("global_step", 0))

    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        # after Lightning restored the callbacks from the checkpoint and before anything is logged
        version, self._resume_version = self._resume_version, None
        if version is None or not trainer.is_global_zero:
            return
        for log in self._logs(trainer):
            log.continue_version(version, self._resume_step)
        self.version = version

    def on_save_checkpoint(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, checkpoint: dict[str, Any]
    ) -> None:
        if trainer.is_global_zero:  # the rows up to the checkpoint are on disk before it is
            for log in self._logs(trainer):
                log.save()
