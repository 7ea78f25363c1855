"""A run folder holds one run: refused when it holds another, locked while a run writes into it.

:func:`open_run` is the first thing a recipe does with its ``--out`` (after the data is known):

- a folder that holds an earlier run (its ``config.yaml``, checkpoints, cache or metrics) is
  refused, before anything is written, unless ``--resume`` (continue it) or ``--overwrite``
  (clear its outputs first) is given;
- ``--resume`` compares this run's configuration with the folder's ``config.yaml``, and the data
  it selects (sequences, camera, association tolerance) with ``data_selection.yaml``, and refuses
  any difference that changes results, naming the fields; the file is never rewritten on resume (a
  hand edit stays as it is); the evaluation outputs of the earlier invocation stay until the run
  has written its own (:func:`staged_outputs`: they are written beside the old ones and swapped in
  at the end, so that a run killed while it evaluates leaves the earlier outputs whole);
- ``--overwrite`` refuses an input of the run (``--init``, ``--root`` ...) that lies inside what it
  would clear, before anything is removed;
- a lock (``fcntl.flock`` on ``DIR/.run.lock``, which holds the writer's process id) keeps a second
  run out of a folder while the first writes into it; the kernel releases it when its process ends,
  however it ends, so a lock is never mistaken for a stale one.

:func:`open_output` opens the ``--out`` of a command that trains nothing and writes a fixed set of
entries (a prediction, an evaluation): it refuses a folder that holds a training run whatever the
flags (its evaluation would be replaced), refuses an earlier output unless ``--overwrite``, and has
the new files written beside the old and swapped in at the end; a command that fails leaves the
folder as it found it (a folder it created is removed).

In a multi-process (DDP) run only the launching process checks and locks: Lightning's launcher
starts the other ranks after it, into the folder it prepared.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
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
    "open_output",
    "record_config",
    "record_selection",
    "result_differences",
    "closing_summary",
    "staged_outputs",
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
# Written again at the end of every invocation, and replaced as a whole (staged_outputs).
EVALUATION_OUTPUTS = ("metrics.json", "results.md", "trajectories", "plots")
# Hidden folders of an evaluation being written (staging) and of the outputs it replaces (aside).
STAGING_PREFIX, ASIDE_PREFIX = ".staging-", ".replaced-"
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


def _launching_process() -> bool:
    """Whether this process is the one a user started (not a rank Lightning launched after it)."""
    return all(os.environ.get(name, "0") == "0" for name in ("LOCAL_RANK", "NODE_RANK", "RANK"))


@dataclass
class RunFolder:
    """An opened run folder: where the run writes, since when, and its lock (released at exit)."""

    path: Path
    started: float = field(default_factory=time.time)
    lock: Path | None = None
    _lock_fd: int | None = field(default=None, repr=False)

    def release(self) -> None:
        """Remove the lock file and drop the lock, if this process holds it."""
        if self._lock_fd is not None:
            if self.lock is not None:
                self.lock.unlink(missing_ok=True)  # while still locked: no one else holds this file
            os.close(self._lock_fd)
        self.lock, self._lock_fd = None, None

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


def _lock_holder(fd: int) -> str:
    """The process id written in a lock file, or ``"unknown"`` while its holder has yet to write it."""
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").split()
    except OSError:
        text = []
    return text[0] if text and text[0].isdigit() else "unknown"


def _lock(path: Path) -> tuple[Path, int]:
    """Take ``path``'s lock: ``(lock file, its open descriptor)``, held until the descriptor closes."""
    lock = path / LOCK
    while True:
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _lock_holder(fd)
            os.close(fd)
            raise RunFolderError(
                f"--out {path}: another run (process {holder}) is writing into it ({lock}); wait for it to "
                "end or choose another --out"
            ) from None
        try:  # the last holder removes the file as it releases it: lock the file that is there now
            current = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            current = False
        if not current:
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return lock, fd


def _earlier_run(path: Path) -> list[str]:
    found = [name for name in OUTPUTS if (path / name).exists()]
    found += [f"{p.parent.name}/" for p in sorted(path.glob("*/config.yaml")) if p.parent.name not in OUTPUTS]
    return found


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` is ``folder`` or lies below it (links resolved)."""
    return path.resolve().is_relative_to(folder.resolve())


def _refuse_inputs_inside(path: Path, earlier: Sequence[str], inputs: Mapping[str, Path | None]) -> None:
    """Refuse an input that ``--overwrite`` would remove with the earlier run's ``earlier`` entries."""
    for flag, given in inputs.items():
        if given is None:
            continue
        for name in earlier:
            if _inside(Path(given), path / name.rstrip("/")):
                raise RunFolderError(
                    f"{flag} {given}: it is part of the run in --out {path}, which --overwrite would remove; "
                    "copy it out of the folder first or choose another --out"
                )


def _recover(path: Path) -> None:
    """Undo what a killed :func:`staged_outputs` left: outputs moved aside go back, staging goes."""
    for aside in sorted(path.glob(f"{ASIDE_PREFIX}*")):
        for entry in aside.iterdir():
            if not (path / entry.name).exists():
                os.replace(entry, path / entry.name)
        shutil.rmtree(aside, ignore_errors=True)
    for stage in path.glob(f"{STAGING_PREFIX}*"):
        shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def staged_outputs(folder: Path, names: Sequence[str] = EVALUATION_OUTPUTS) -> Iterator[Path]:
    """A fresh hidden folder in ``folder`` to write the outputs ``names`` into, swapped in at the end.

    When the block ends normally, each of ``names`` is replaced by the staged one (a file by
    ``os.replace``; a folder is moved aside first, then the new one moved in), and one the block did
    not write is removed: the outputs are this invocation's. When it raises, ``folder`` keeps its
    earlier outputs and the staging folder is removed; after a kill, :func:`open_run` removes it
    (and puts back a folder a kill left moved aside).
    """
    stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=folder))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    aside = Path(tempfile.mkdtemp(prefix=ASIDE_PREFIX, dir=folder))
    for name in names:
        new, old = stage / name, folder / name
        if new.is_file() and not old.is_dir():
            os.replace(new, old)
            continue
        if old.exists() or old.is_symlink():
            os.replace(old, aside / name)
        if new.exists():
            os.replace(new, old)
    shutil.rmtree(aside)
    shutil.rmtree(stage)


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
    inputs: Mapping[str, Path | None] | None = None,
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
        inputs: flag -> the file it names (``--init``, ``--root`` ...), checked with ``overwrite``.

    Raises:
        RunFolderError: ``path`` holds an earlier run and neither flag is given, another run holds
            its lock, ``--resume`` finds other settings (naming them), or ``overwrite`` would remove
            an input of the run (naming its flag).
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
    if overwrite:
        _refuse_inputs_inside(run.path, earlier, inputs or {})
    run.path.mkdir(parents=True, exist_ok=True)
    run.lock, run._lock_fd = _lock(run.path)
    atexit.register(run.release)
    try:
        _recover(run.path)
        if resume and config is not None:
            record_config(run.path, config, resume=True)  # refuses other settings before anything changes
        if resume and selection is not None:
            record_selection(run.path, selection, resume=True)
        for name in earlier if overwrite else ():
            _remove(run.path / name.rstrip("/"))
        if config is not None:
            record_config(run.path, config, resume=resume)
        if selection is not None:
            record_selection(run.path, selection, resume=resume)
    except BaseException:
        run.release()
        raise
    return run


def _first_missing(path: Path) -> Path | None:
    """The outermost of ``path`` and its parents that does not exist (None when ``path`` exists)."""
    missing = None
    while not os.path.lexists(path):
        missing, path = path, path.parent
    return missing


@contextlib.contextmanager
def open_output(path: Path, names: Sequence[str], *, overwrite: bool, what: str) -> Iterator[tuple[RunFolder, Path]]:
    """Open ``path`` (``--out``) for a command that trains nothing and writes the entries ``names``.

    Yields ``(run, stage)``: the locked folder and a hidden folder in it to write into. When the
    block ends normally the staged entries replace ``names`` in the folder (:func:`staged_outputs`);
    when it raises the folder is left as it was found: an earlier output whole, and a folder this
    call created removed.

    Args:
        path: the folder.
        names: the top-level entries the command writes (the earlier ones are replaced whole).
        overwrite: replace an earlier output (``--overwrite``).
        what: what the command writes, for the messages ("prediction", "evaluation").

    Raises:
        RunFolderError: ``path`` holds a training run (whatever ``overwrite`` says), an earlier
            output without ``overwrite``, or another run holds its lock.
    """
    folder = Path(path)
    training = [name for name in _earlier_run(folder) if name.rstrip("/") not in names] if folder.is_dir() else []
    if training:
        raise RunFolderError(
            f"--out {folder} holds a training run ({', '.join(training)}); the {what} would replace its "
            "evaluation: choose another --out"
        )
    earlier = [name + "/" * (folder / name).is_dir() for name in names if os.path.lexists(folder / name)]
    if earlier and not overwrite:
        raise RunFolderError(
            f"--out {folder} holds an earlier {what} ({', '.join(earlier)}); pass --overwrite to replace it, "
            "or choose another --out"
        )
    created = _first_missing(folder)
    folder.mkdir(parents=True, exist_ok=True)
    run = RunFolder(folder)
    try:
        run.lock, run._lock_fd = _lock(folder)
        _recover(folder)
        with staged_outputs(folder, names) as stage:
            yield run, stage
    except BaseException:
        run.release()
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        raise
    run.release()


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
