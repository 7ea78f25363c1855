"""A run folder holds one run: refused when it holds another, locked while a run writes into it.

:func:`open_run` is the first thing a recipe does with its ``--out`` (after the data is known):

- a folder that holds an earlier run (its ``config.yaml``, checkpoints, cache or metrics) is
  refused, before anything is written, unless ``--resume`` (continue it) or ``--overwrite``
  (clear its outputs first) is given;
- ``--resume`` compares this run's configuration with the folder's ``config.yaml``, and the data
  it selects (sequences, camera, association tolerance) with ``data_selection.yaml``, and refuses
  any difference that changes results, naming the fields; the file is never rewritten on resume (a
  hand edit stays as it is); the evaluation outputs of the earlier invocation are cleared, as the run
  writes them again at its end;
- a lock file (``DIR/.run.lock``, holding the writer's process id) keeps a second run out of a
  folder while the first writes into it; a lock whose process is gone is taken over.

In a multi-process (DDP) run only the launching process checks and locks: Lightning's launcher
starts the other ranks after it, into the folder it prepared.
"""

from __future__ import annotations

import atexit
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ltmvo.config import ExperimentConfig, load_config, save_config
from ltmvo.errors import LtmvoError
from ltmvo.files import atomic_write

__all__ = [
    "RunFolderError",
    "RunFolder",
    "open_run",
    "record_config",
    "record_selection",
    "result_differences",
    "closing_summary",
]

LOCK = ".run.lock"
# What a run writes at its top level (ablations: also one such folder per variant).
OUTPUTS = (
    "config.yaml",
    "data_selection.yaml",
    "stage1",
    "stage1.pt",
    "cache",
    "stage2",
    "stage2.pt",
    "metrics.json",
    "results.md",
    "trajectories",
    "plots",
)
# Written again at the end of every invocation: cleared when a run resumes.
EVALUATION_OUTPUTS = ("metrics.json", "results.md", "trajectories", "plots")
# Settings that change how a run is executed, never its results.
NOT_RESULTS = ("name", "data.num_workers")


class RunFolderError(LtmvoError):
    """``--out`` holds another run, is locked by a running one, or was made with other settings."""


def _flat(d: dict, prefix: str = "") -> dict:
    items: dict = {}
    for key, value in d.items():
        path = f"{prefix}{key}"
        items.update(_flat(value, path + ".") if isinstance(value, dict) else {path: value})
    return items


def result_differences(earlier: ExperimentConfig, now: ExperimentConfig) -> list[str]:
    """The dotted fields, other than :data:`NOT_RESULTS`, where ``now`` differs from ``earlier``,
    as ``"optim.seed (0 there, 1 here)"``."""
    a, b = _flat(earlier.to_dict()), _flat(now.to_dict())
    keys = [k for k in dict.fromkeys([*a, *b]) if k not in NOT_RESULTS and a.get(k) != b.get(k)]
    return [f"{k} ({a.get(k)!r} there, {b.get(k)!r} here)" for k in keys]


def record_config(folder: Path, config: ExperimentConfig, *, resume: bool) -> Path:
    """Write ``folder/config.yaml``, or on ``resume`` check the one there against ``config``.

    Raises:
        RunFolderError: on resume, the recorded configuration differs in a field that changes results.
        ConfigError: the recorded ``config.yaml`` is not a valid configuration (file and key named).
    """
    path = folder / "config.yaml"
    if resume and path.is_file():
        differ = result_differences(load_config(path), config)
        if differ:
            raise RunFolderError(
                f"--resume: {path} was made with other settings: {'; '.join(differ)}; resume with the "
                "same settings, or pass --overwrite to replace the run"
            )
        return path
    return save_config(path, config)


def record_selection(folder: Path, selection: dict, *, resume: bool) -> Path:
    """Write ``folder/data_selection.yaml`` (what the configuration does not hold: the training and
    test sequences, the camera, the association tolerance), or on ``resume`` check the one there.

    Raises:
        RunFolderError: on resume, the recorded selection differs (the keys named).
    """
    path = folder / "data_selection.yaml"
    if resume and path.is_file():
        try:
            recorded = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
            raise RunFolderError(f"--resume: {path}: unreadable ({error})") from None
        differ = [
            f"{key} ({recorded.get(key)!r} there, {selection.get(key)!r} here)"
            for key in sorted(set(recorded) | set(selection))
            if recorded.get(key) != selection.get(key)
        ]
        if differ:
            raise RunFolderError(
                f"--resume: {path} was made with other data: {'; '.join(differ)}; resume with the same "
                "data, or pass --overwrite to replace the run"
            )
        return path
    return atomic_write(path, yaml.safe_dump(selection, sort_keys=True))


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _launching_process() -> bool:
    """Whether this process is the one a user started (not a rank Lightning launched after it)."""
    return all(os.environ.get(name, "0") == "0" for name in ("LOCAL_RANK", "NODE_RANK", "RANK"))


@dataclass
class RunFolder:
    """An opened run folder: where the run writes, since when, and its lock (released at exit)."""

    path: Path
    started: float = field(default_factory=time.time)
    lock: Path | None = None

    def release(self) -> None:
        """Remove the lock if it is still this process's."""
        if self.lock is not None:
            try:
                if self.lock.read_text().split()[0] == str(os.getpid()):
                    self.lock.unlink()
            except (OSError, IndexError):
                pass
            self.lock = None

    def written(self) -> list[str]:
        """The top-level entries of the folder that this run wrote (folders with a slash)."""
        names = []
        for entry in sorted(self.path.iterdir()) if self.path.is_dir() else []:
            if entry.name == LOCK:
                continue
            files = [entry] if entry.is_file() else [p for p in entry.rglob("*") if p.is_file()]
            if any(p.stat().st_mtime >= self.started - 1 for p in files):
                names.append(entry.name + ("/" if entry.is_dir() else ""))
        return names


def _lock(path: Path) -> Path:
    lock = path / LOCK
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                pid = int(lock.read_text().split()[0])
            except (OSError, ValueError, IndexError):
                pid = -1
            if pid > 0 and _process_alive(pid):
                raise RunFolderError(
                    f"--out {path}: another run (process {pid}) is writing into it ({lock}); wait for it to "
                    "end or choose another --out"
                ) from None
            lock.unlink(missing_ok=True)  # its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        return lock
    raise RunFolderError(f"--out {path}: cannot take the lock {lock}")


def _earlier_run(path: Path) -> list[str]:
    found = [name for name in OUTPUTS if (path / name).exists()]
    found += [f"{p.parent.name}/" for p in sorted(path.glob("*/config.yaml")) if p.parent.name not in OUTPUTS]
    return found


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def open_run(
    path: Path,
    config: ExperimentConfig | None,
    *,
    resume: bool,
    overwrite: bool,
    selection: dict | None = None,
) -> RunFolder:
    """Open ``path`` for this run: refuse another run's folder, lock it, record ``config``.

    Args:
        path: the run folder (``--out``).
        config: the run's configuration, written to ``config.yaml`` (None: a run that trains
            nothing, such as an evaluation).
        resume: continue the run in ``path`` (its ``config.yaml`` must agree with ``config``).
        overwrite: clear an earlier run's outputs first.
        selection: the data the run selects beyond its configuration (plain values), recorded in
            ``data_selection.yaml`` and compared on resume; None records nothing.

    Raises:
        RunFolderError: ``path`` holds an earlier run and neither flag is given, another run holds
            its lock, or ``--resume`` finds other settings (naming them).
    """
    run = RunFolder(Path(path))
    if not _launching_process():
        return run
    earlier = _earlier_run(run.path) if run.path.is_dir() else []
    if earlier and not (resume or overwrite):
        raise RunFolderError(
            f"--out {run.path} holds an earlier run ({', '.join(earlier)}); pass --resume to continue it, "
            "--overwrite to replace it, or choose another --out"
        )
    run.path.mkdir(parents=True, exist_ok=True)
    run.lock = _lock(run.path)
    atexit.register(run.release)
    try:
        if resume and config is not None:
            record_config(run.path, config, resume=True)  # refuses other settings before anything changes
        if resume and selection is not None:
            record_selection(run.path, selection, resume=True)
        for name in earlier if overwrite else EVALUATION_OUTPUTS if resume else ():
            _remove(run.path / name.rstrip("/"))
        if config is not None:
            record_config(run.path, config, resume=resume)
        if selection is not None:
            record_selection(run.path, selection, resume=resume)
    except BaseException:
        run.release()
        raise
    return run


def closing_summary(run: RunFolder, results: Sequence) -> str:
    """What a recipe prints at the end: the run's ``results.md`` (the same rows: the methods, the blind
    estimates, the depth table) and the files this run wrote; without one, the table of ``results``."""
    from ltmvo.evaluation.results import results_markdown
    from recipes.experiment.distributed import rank_and_world_size

    rank, world_size = rank_and_world_size()
    if rank != 0:
        return f"rank {rank} of {world_size}: training done; rank 0 evaluates and writes the results in {run.path}/"
    written = run.path / "results.md"
    if written.is_file():
        table = written.read_text(encoding="utf-8").rstrip("\n") + "\n"
    else:
        rows = [r.row for r in results if r.row is not None]
        table = results_markdown(rows) if rows else "(no ground truth: no metrics)"
    return f"{table}\nWritten in {run.path}/: {', '.join(run.written()) or 'nothing'}"
