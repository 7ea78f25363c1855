"""The console commands of pyproject's [project.scripts]: each resolves, runs as the form it stands for,
and is named in the README."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

import pytest
import yaml

from tests.helpers import ROOT

tomllib = pytest.importorskip("tomllib")  # Python 3.11 on

SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    """``name`` as pip's wrapper runs it: ``sys.exit(FUNCTION())`` with ``sys.argv[0]`` the command."""
    module, function = SCRIPTS[name].split(":")
    code = f"import sys; sys.argv[0] = {name!r}; from {module} import {function}; sys.exit({function}())"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )


def test_the_four_commands_resolve_to_functions():
    assert set(SCRIPTS) == {"ltmvo-train", "ltmvo-predict", "ltmvo-eval", "ltmvo-export"}
    for target in SCRIPTS.values():
        module, function = target.split(":")
        assert callable(getattr(importlib.import_module(module), function)), target


def test_the_readme_names_each_command():
    readme = (ROOT / "README.md").read_text()
    for name in SCRIPTS:
        assert f"`{name}" in readme, name


def test_ltmvo_train_runs_the_named_recipe():
    done = run_script("ltmvo-train", "baseline", "--preset", "smoke", "--print-config", "--optim.lr", "0.125")
    assert done.returncode == 0, done.stderr
    printed = yaml.safe_load(done.stdout)
    assert printed["optim"]["lr"] == 0.125 and printed["name"] == "baseline-smoke"
    assert printed["run"]["preset"] == "smoke"


def test_ltmvo_train_names_an_unknown_recipe_in_one_line():
    done = run_script("ltmvo-train", "two_stages", "--preset", "smoke")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "ltmvo-train: error: RECIPE: expected one of baseline, one_layer, two_layer, two_stage, ablations, "
        "pretrain_pose_encoder, pretrain_depth_net; got 'two_stages'"
    ]


@pytest.mark.parametrize(
    ("name", "words"),
    [
        ("ltmvo-train", "RECIPE"),
        ("ltmvo-predict", "--checkpoint"),
        ("ltmvo-eval", "--stride"),
        ("ltmvo-export", "--format"),
    ],
)
def test_each_command_has_its_forms_help(name, words):
    done = run_script(name, "--help")
    assert done.returncode == 0, done.stderr
    assert words in done.stdout
