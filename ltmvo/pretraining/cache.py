"""The on-disk cache of pretraining checkpoints, shared by the pose and the depth pretraining.

An entry is one file whose name carries a hash of everything that determines its weights, so a
change of any of them trains anew. A cached file that cannot be read (a truncated copy) is moved
aside, with a warning, and trained again. Processes that fill the same entry at once take turns
(``fcntl.flock`` on ``<file>.lock``): the second waits and reuses what the first trained.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from os import PathLike
from pathlib import Path
from typing import Any

from ltmvo.errors import LtmvoError
from ltmvo.nn.weights import read_weights

__all__ = ["cache_folder", "cache_digest", "cached"]


def cache_folder(cache_dir: str | PathLike[str] | None) -> Path:
    """``cache_dir``, or ``~/.cache/ltmvo/pretraining`` when None."""
    return Path(cache_dir) if cache_dir is not None else Path.home() / ".cache" / "ltmvo" / "pretraining"


def cache_digest(key: Mapping[str, Any]) -> str:
    """12 hex digits of the SHA-256 of ``key`` as sorted JSON."""
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]


def cached(path: Path, file_format: str, fill: Callable[[Path], Path]) -> Path:
    """The checkpoint ``path`` if it holds a whole checkpoint of ``file_format``; else ``fill(path)``
    (which trains and writes it), under the entry's lock."""
    if _usable(path, file_format):
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with _filling(path):  # another process filling the same entry: wait for it, then reuse its file
        if _usable(path, file_format):
            return path
        if path.exists():
            aside = path.with_name(f"{path.name}.broken-{time.strftime('%Y%m%d-%H%M%S')}")
            os.replace(path, aside)
            warnings.warn(
                f"{path}: the cached pretraining checkpoint cannot be read (truncated or damaged); moved to "
                f"{aside.name} and trained again",
                stacklevel=3,
            )
        return fill(path)


def _usable(path: Path, file_format: str) -> bool:
    """Whether ``path`` is a whole checkpoint of ``file_format`` (read without unpickling code)."""
    if not path.is_file():
        return False
    try:
        data = read_weights(path)
    except LtmvoError:
        return False
    return isinstance(data, dict) and data.get("format") == file_format and isinstance(data.get("state_dict"), dict)


@contextlib.contextmanager
def _filling(path: Path) -> Iterator[None]:
    """Hold the lock of the cache entry ``path`` (``fcntl.flock`` on ``<path>.lock``), saying so on
    stderr while another process holds it."""
    with open(path.with_name(f"{path.name}.lock"), "a+b") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"waiting for another process that pretrains {path.name} ...", file=sys.stderr, flush=True)
            fcntl.flock(handle, fcntl.LOCK_EX)
        yield
