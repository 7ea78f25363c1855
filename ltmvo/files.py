"""Atomic file writes: readers never see a half-written file, a failed write keeps the old one.

:func:`atomic_write` writes into ``.<name>.<pid>.<random>.ltmvo-tmp`` beside the target (mode
0600) and renames it. A process killed during a write leaves that file behind; the first write of a
later process into the same folder removes such orphans (:func:`remove_orphans`): temporary files
older than the current process whose writer is no longer running.

:func:`unwritable` tells, before any work, why a file or folder could not be written there: a name
too long for the file system, a file where a folder is needed, a folder that refuses new files.
"""

from __future__ import annotations

import os
import re
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["TEMP_SUFFIX", "atomic_write", "remove_orphans", "unwritable"]

TEMP_SUFFIX = ".ltmvo-tmp"
_TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.(?P<pid>\d+)\.[A-Za-z0-9_]+" + re.escape(TEMP_SUFFIX) + "$")
# when this process started, near enough: every file an earlier process left is older
_STARTED = time.time()
_scanned: set[Path] = set()
_scanned_lock = threading.Lock()
# the longest temporary-name prefix and suffix atomic_write adds to a file's name
_TEMP_EXTRA = len(".." + "4194304" + "." + "xxxxxxxx") + len(TEMP_SUFFIX)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_orphans(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that interrupted :func:`atomic_write` calls left in ``folder``.

    A file counts as an orphan when its name is the writer's (``.<name>.<pid>.<random>.ltmvo-tmp``),
    it is older than the current process, and process ``pid`` no longer runs on this machine; a
    concurrent writer's file is left alone.

    Returns:
        the files removed (none when ``folder`` does not exist).
    """
    removed = []
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for entry in entries:
        match = _TEMP_NAME.match(entry.name)
        if match is None or not entry.is_file(follow_symlinks=False):
            continue
        try:
            if entry.stat(follow_symlinks=False).st_mtime >= _STARTED or _running(int(match["pid"])):
                continue
            os.unlink(entry.path)
        except FileNotFoundError:  # another process removed it first
            continue
        removed.append(Path(entry.path))
    return removed


def _remove_orphans_once(folder: Path) -> None:
    key = folder.resolve()
    with _scanned_lock:
        if key in _scanned:
            return
        _scanned.add(key)
    remove_orphans(folder)


def atomic_write(path: str | os.PathLike, data: str | bytes | Callable[[BinaryIO], None]) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    Args:
        path: the file to (re)place; its folder is created.
        data: text (written as UTF-8), bytes, or a function that writes into the open binary file
            (e.g. ``lambda f: torch.save(obj, f)``).

    Returns:
        ``path``. The file gets the usual permissions (0666 less the umask), not the temporary
        file's private 0600. The first write into a folder in a process also removes the orphaned
        temporary files of earlier processes there (:func:`remove_orphans`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans_once(path.parent)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=TEMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as handle:
            if callable(data):
                data(handle)
            else:
                handle.write(data.encode("utf-8") if isinstance(data, str) else data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def unwritable(path: str | os.PathLike, *, folder: bool = False) -> str | None:
    """Why ``path`` could not be written (None where it can, as far as can be told before writing).

    Args:
        path: a file that :func:`atomic_write` would write, or with ``folder`` a folder that would
            be created (with its missing parents) and written into.
        folder: ``path`` is a folder.

    The check creates nothing that stays: it opens (and drops at once) an unnamed temporary file
    in the nearest existing folder, the only test that file systems such as ``/proc`` answer
    truthfully (their permission bits allow what they refuse).
    """
    path = Path(path)
    ancestor = path
    while not os.path.lexists(ancestor):
        if ancestor == ancestor.parent:
            break
        ancestor = ancestor.parent
    if ancestor == path:
        if folder and not path.is_dir():
            return "is a file, not a folder"
        if not folder and path.is_dir():
            return "is a folder"
    elif not ancestor.is_dir():
        return f"{ancestor} is not a folder"
    name_max = _name_max(ancestor if ancestor.is_dir() else ancestor.parent)
    missing = path.relative_to(ancestor).parts if ancestor != path else ()
    for part in missing:
        if len(os.fsencode(part)) > name_max:
            return f"the name {part[:24]}... is longer than the file system allows ({name_max} bytes)"
    if not folder and len(os.fsencode(path.name)) + _TEMP_EXTRA > name_max:
        return f"the name {path.name[:24]}... is too long for the file system ({name_max} bytes)"
    probe = path if ancestor == path and folder else ancestor if ancestor.is_dir() else ancestor.parent
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as error:
        return f"cannot write in {probe} ({error.strerror or error})"
    return None
