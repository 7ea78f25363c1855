"""The atomic writer: replace or keep, permissions, and the orphans a killed writer leaves."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ltmvo.files import TEMP_SUFFIX, atomic_write, remove_orphans

_KILLED_WRITE = """
import os, signal, sys, torch
from ltmvo.files import atomic_write

def write(handle):
    torch.save({"w": torch.zeros(1000)}, handle)
    handle.flush()
    os.kill(os.getpid(), signal.SIGKILL)  # killed in the middle of writing stage1.pt

atomic_write(sys.argv[1], write)
"""


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_writes_text_bytes_and_streams_and_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "sub" / "a.txt"
    assert atomic_write(target, "é\n") == target and target.read_text(encoding="utf-8") == "é\n"
    atomic_write(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    atomic_write(target, lambda handle: handle.write(b"streamed"))
    assert target.read_bytes() == b"streamed"
    umask = os.umask(0)
    os.umask(umask)
    assert _mode(target) == 0o666 & ~umask

    def fail(handle):
        handle.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, fail)
    assert target.read_bytes() == b"streamed"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.txt"]


def test_a_killed_write_leaves_an_orphan_that_the_next_process_removes(tmp_path):
    target = tmp_path / "stage1.pt"
    killed = subprocess.run([sys.executable, "-c", _KILLED_WRITE, str(target)], capture_output=True)
    assert killed.returncode == -9
    (orphan,) = tmp_path.iterdir()
    assert not target.exists() and orphan.name.startswith(".stage1.pt.") and orphan.name.endswith(TEMP_SUFFIX)
    assert _mode(orphan) == 0o600

    # the next run's first write into the folder (here: another file) removes it
    again = "import sys; from ltmvo.files import atomic_write; atomic_write(sys.argv[1], 'ok')"
    subprocess.run([sys.executable, "-c", again, str(tmp_path / "config.yaml")], check=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.yaml"]


def test_remove_orphans_spares_running_writers_new_files_and_other_names(tmp_path):
    old = time.time() - 3600
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
        dead_pid = int(dead.stdout)
        names = {
            "orphan": f".stage1.pt.{dead_pid}.abc_123{TEMP_SUFFIX}",
            "running": f".stage1.pt.{sleeper.pid}.abc_123{TEMP_SUFFIX}",
            "mine": f".stage2.pt.{os.getpid()}.xyz{TEMP_SUFFIX}",
            "other": f"notes.{dead_pid}.abc{TEMP_SUFFIX}",
            "plain": "stage1.pt",
        }
        for name in names.values():
            (tmp_path / name).write_bytes(b"x")
            os.utime(tmp_path / name, (old, old))
        fresh = tmp_path / f".m.json.{dead_pid}.q{TEMP_SUFFIX}"
        fresh.write_bytes(b"x")  # younger than this process: not judged an orphan
        assert remove_orphans(tmp_path) == [tmp_path / names["orphan"]]
        kept = {name for key, name in names.items() if key != "orphan"} | {fresh.name}
        assert {p.name for p in tmp_path.iterdir()} == kept
    finally:
        sleeper.kill()
        sleeper.wait()
    assert remove_orphans(tmp_path / "missing") == []
