"""A run folder holds one run: refusal, --overwrite, --resume's comparison, the lock, what was written."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import replace

import pytest
import yaml

from ltmvo.config import ConfigError, experiment_preset, load_config, save_config
from recipes.experiment.run_folder import LOCK, RunFolderError, open_run, result_differences, staged_outputs


@pytest.fixture
def config():
    return experiment_preset("two_stage", "smoke")


def _earlier_run(path, config):
    path.mkdir(parents=True, exist_ok=True)
    save_config(path / "config.yaml", config)
    (path / "stage1.pt").write_bytes(b"weights")
    (path / "trajectories").mkdir()
    (path / "trajectories" / "09.txt").write_text("old\n")
    (path / "notes.txt").write_text("the user's own file\n")
    for file in path.rglob("*"):
        os.utime(file, (time.time() - 3600,) * 2)  # from an earlier session


def test_a_folder_with_an_earlier_run_is_refused_before_anything_is_written(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "run").rglob("*")}
    with pytest.raises(
        RunFolderError, match=r"holds an earlier run \(config\.yaml, stage1\.pt, trajectories\).*--resume"
    ):
        open_run(tmp_path / "run", replace(config, name="other"), resume=False, overwrite=False)
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "run").rglob("*")} == before
    assert not (tmp_path / "run" / LOCK).exists()


def test_overwrite_clears_the_runs_outputs_and_nothing_else(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    other = replace(config, optim=replace(config.optim, seed=4))
    run = open_run(tmp_path / "run", other, resume=False, overwrite=True)
    run.release()
    assert not (tmp_path / "run" / "stage1.pt").exists() and not (tmp_path / "run" / "trajectories").exists()
    assert (tmp_path / "run" / "notes.txt").is_file()
    assert load_config(tmp_path / "run" / "config.yaml") == other
    assert run.written() == ["config.yaml"]


def test_resume_refuses_other_settings_naming_them_and_keeps_the_file(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    text = (tmp_path / "run" / "config.yaml").read_text()
    changed = replace(config, optim=replace(config.optim, seed=1), data=replace(config.data, stride=2))
    with pytest.raises(RunFolderError, match=r"data\.stride \(1 there, 2 here\); optim\.seed \(0 there, 1 here\)"):
        open_run(tmp_path / "run", changed, resume=True, overwrite=False)
    assert (tmp_path / "run" / "config.yaml").read_text() == text and (tmp_path / "run" / "stage1.pt").is_file()
    # what changes only how the run executes is no difference; the recorded file stays as it is
    workers = replace(config, name="renamed", data=replace(config.data, num_workers=3))
    run = open_run(tmp_path / "run", workers, resume=True, overwrite=False)
    run.release()
    assert (tmp_path / "run" / "config.yaml").read_text() == text
    assert (tmp_path / "run" / "stage1.pt").is_file()  # kept: the run continues from it
    # the earlier evaluation stays until the run's own replaces it (staged_outputs)
    assert (tmp_path / "run" / "trajectories" / "09.txt").read_text() == "old\n"


def test_resume_refuses_a_hand_edited_config_that_differs_and_names_a_broken_one(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    data = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    data["loss"]["alpha"] = 0.5
    (tmp_path / "run" / "config.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(RunFolderError, match=r"loss\.alpha \(0\.5 there, 0\.85 here\)"):
        open_run(tmp_path / "run", config, resume=True, overwrite=False)
    (tmp_path / "run" / "config.yaml").write_text("loss:\n  alpha: [\n")
    with pytest.raises(ConfigError, match=r"config\.yaml, line"):
        open_run(tmp_path / "run", config, resume=True, overwrite=False)
    assert (tmp_path / "run" / "config.yaml").read_text() == "loss:\n  alpha: [\n"


def test_result_differences_ignore_the_name_and_the_workers(config):
    assert result_differences(config, replace(config, name="x", data=replace(config.data, num_workers=2))) == []
    assert result_differences(config, replace(config, model=replace(config.model, use_memory=False))) == [
        "model.use_memory (True there, False here)"
    ]


HOLD = """
import sys, time
from ltmvo.config import experiment_preset
from recipes.experiment.run_folder import open_run
open_run(sys.argv[1], experiment_preset("two_stage", "smoke"), resume=True, overwrite=False)
print("locked", flush=True)
time.sleep(60)
"""


def _holder(folder) -> subprocess.Popen:
    """Another process that holds ``folder``'s lock until it is killed."""
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_a_second_run_into_a_locked_folder_is_refused_until_the_first_ends(tmp_path, config):
    open_run(tmp_path / "run", config, resume=False, overwrite=False).release()
    holder = _holder(tmp_path / "run")
    try:
        with pytest.raises(RunFolderError, match=rf"another run \(process {holder.pid}\) is writing into it"):
            open_run(tmp_path / "run", config, resume=True, overwrite=False)
        assert load_config(tmp_path / "run" / "config.yaml") == config  # the first run's files untouched
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone, killed without releasing: the kernel dropped its lock, which is taken over
    second = open_run(tmp_path / "run", config, resume=True, overwrite=False)
    assert (tmp_path / "run" / LOCK).read_text().split()[0] == str(os.getpid())
    second.release()
    assert not (tmp_path / "run" / LOCK).exists()


def test_a_lock_read_before_its_pid_is_written_is_not_taken_for_a_stale_one(tmp_path, config):
    open_run(tmp_path / "run", config, resume=False, overwrite=False).release()
    holder = _holder(tmp_path / "run")
    try:
        (tmp_path / "run" / LOCK).write_text("")  # as a reader sees it between creation and the pid
        with pytest.raises(RunFolderError, match=r"another run \(process unknown\) is writing into it"):
            open_run(tmp_path / "run", config, resume=True, overwrite=False)
        assert (tmp_path / "run" / LOCK).exists()
    finally:
        holder.kill()
        holder.wait()


def test_written_lists_only_what_this_run_wrote(tmp_path, config):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "old.txt").write_text("")
    os.utime(tmp_path / "run" / "old.txt", (time.time() - 3600,) * 2)
    run = open_run(tmp_path / "run", config, resume=False, overwrite=False)
    (tmp_path / "run" / "plots").mkdir()
    (tmp_path / "run" / "plots" / "a.png").write_bytes(b"")
    assert run.written() == ["config.yaml", "plots/"]
    run.release()


def test_resume_refuses_other_data_naming_it(config, tmp_path):
    selection = {"train": ["synthetic-000"], "test": ["synthetic-009", "synthetic-010"], "camera": 2}
    run = open_run(tmp_path / "run", config, resume=False, overwrite=False, selection=selection)
    run.release()
    assert yaml.safe_load((tmp_path / "run" / "data_selection.yaml").read_text()) == selection
    other = {**selection, "test": ["synthetic-010"]}
    with pytest.raises(RunFolderError, match=r"other data: test \(\['synthetic-009', 'synthetic-010'\] there"):
        open_run(tmp_path / "run", config, resume=True, overwrite=False, selection=other)
    open_run(tmp_path / "run", config, resume=True, overwrite=False, selection=selection).release()


KILLED_WHILE_EVALUATING = """
import os, signal, sys
from ltmvo.config import experiment_preset
from recipes.experiment.run_folder import open_run, staged_outputs
run = open_run(sys.argv[1], experiment_preset("two_stage", "smoke"), resume=True, overwrite=False)
with staged_outputs(run.path) as stage:
    (stage / "metrics.json").write_text("{}")
    (stage / "trajectories").mkdir()
    (stage / "trajectories" / "09.txt").write_text("half")
    os.kill(os.getpid(), signal.SIGKILL)
"""


def _evaluated(path):
    """The evaluation outputs of a finished run in ``path``: name -> content."""
    (path / "plots").mkdir()
    (path / "plots" / "09.png").write_bytes(b"png")
    (path / "metrics.json").write_text('{"09": 1}')
    (path / "results.md").write_text("| table |\n")
    return {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()}


def test_a_resume_killed_while_it_evaluates_keeps_every_earlier_output(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    before = _evaluated(tmp_path / "run")
    done = subprocess.run([sys.executable, "-c", KILLED_WHILE_EVALUATING, str(tmp_path / "run")], timeout=120)
    assert done.returncode == -9
    after = {p.relative_to(tmp_path / "run"): p.read_bytes() for p in (tmp_path / "run").rglob("*") if p.is_file()}
    assert {k: v for k, v in after.items() if k.parts[0] != LOCK and not k.parts[0].startswith(".")} == before
    run = open_run(tmp_path / "run", config, resume=True, overwrite=False)  # removes the staging folder
    assert not list((tmp_path / "run").glob(".staging-*"))
    with staged_outputs(run.path) as stage:
        (stage / "metrics.json").write_text('{"09": 2}')
        (stage / "trajectories").mkdir()
        (stage / "trajectories" / "09.txt").write_text("new\n")
    run.release()
    assert (tmp_path / "run" / "metrics.json").read_text() == '{"09": 2}'
    assert (tmp_path / "run" / "trajectories" / "09.txt").read_text() == "new\n"
    assert not (tmp_path / "run" / "plots").exists() and not (tmp_path / "run" / "results.md").exists()
    assert (tmp_path / "run" / "stage1.pt").is_file() and (tmp_path / "run" / "notes.txt").is_file()
    assert [p.name for p in (tmp_path / "run").iterdir() if p.name.startswith(".")] == []


def test_a_failed_evaluation_and_a_swap_cut_short_leave_the_earlier_outputs(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    before = _evaluated(tmp_path / "run")
    run = open_run(tmp_path / "run", config, resume=True, overwrite=False)
    with pytest.raises(RuntimeError), staged_outputs(run.path) as stage:
        (stage / "metrics.json").write_text("{}")
        raise RuntimeError("the evaluation failed")
    run.release()
    # a kill between moving the old folder aside and moving the new one in
    aside = tmp_path / "run" / ".replaced-killed"
    aside.mkdir()
    os.replace(tmp_path / "run" / "plots", aside / "plots")
    open_run(tmp_path / "run", config, resume=True, overwrite=False).release()
    now = {p.relative_to(tmp_path / "run"): p.read_bytes() for p in (tmp_path / "run").rglob("*") if p.is_file()}
    assert now == before


def test_overwrite_refuses_an_input_inside_what_it_would_remove(tmp_path, config):
    _earlier_run(tmp_path / "run", config)
    with pytest.raises(RunFolderError, match=r"--init .*stage1\.pt: it is part of the run in --out .*--overwrite"):
        open_run(
            tmp_path / "run", config, resume=False, overwrite=True, inputs={"--init": tmp_path / "run" / "stage1.pt"}
        )
    assert (tmp_path / "run" / "stage1.pt").read_bytes() == b"weights"
    assert not (tmp_path / "run" / LOCK).exists()
    open_run(tmp_path / "run", config, resume=False, overwrite=True, inputs={"--init": tmp_path / "run" / "notes.txt"})
