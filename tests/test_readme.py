"""README.md: every Python block runs as written (the export block in test_export.py)."""

from __future__ import annotations

import importlib
import re
import shlex

import numpy as np
import pytest
import torch

from tests.helpers import ROOT

README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)


def _block(first_line: str) -> str:
    (block,) = [b for b in BLOCKS if b.startswith(first_line)]
    return block


def test_every_python_block_is_run_by_a_test():
    run_here = [_block("import torch\n"), _block("import gymnasium as gym\n")]
    run_by_export = [b for b in BLOCKS if "onnxruntime.InferenceSession" in b]
    assert len(BLOCKS) == len(run_here) + len(run_by_export) and len(run_by_export) == 1


def test_the_warping_block_runs_and_gives_a_loss_map():
    namespace: dict = {}
    exec(compile(_block("import torch\n"), "README.md", "exec"), namespace)
    assert namespace["warped"].shape == (2, 3, 64, 128) and namespace["loss_map"].shape == (2, 1, 64, 128)
    assert torch.isfinite(namespace["loss_map"]).all() and namespace["valid"].any()


def test_the_gymnasium_block_runs_the_shipped_model(capsys):
    namespace: dict = {}
    exec(compile(_block("import gymnasium as gym\n"), "README.md", "exec"), namespace)
    metrics = namespace["info"]["metrics"]
    assert np.isfinite(metrics["ate_m"]) and metrics["num_poses"] == 200
    assert "ate_m" in capsys.readouterr().out


@pytest.mark.parametrize("line", [line for line in README.splitlines() if "python -m ltmvo.evaluation" in line])
def test_the_evaluation_cli_examples_give_json_a_path(line):
    if "--json" in line:
        assert re.search(r"--json \S+", line), line


def _shell_commands() -> list[list[str]]:
    """The README's shell commands that run a recipe or a module, as argv lists (continuations
    joined, comments dropped), from the program on: ``[program, flag, ...]``."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            for i, word in enumerate(words):
                if word.startswith("recipes/") and word.endswith(".py"):
                    commands.append([word, *words[i + 1 :]])
                elif word == "-m" and i + 1 < len(words):
                    commands.append([f"-m {words[i + 1]}", *words[i + 2 :]])
    return commands


def _help(program: str, capsys) -> str:
    module = program.removeprefix("-m ") if program.startswith("-m ") else program.removesuffix(".py").replace("/", ".")
    main = _entry_point(module)
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


def _entry_point(module: str):
    """``module``'s ``main``, or its package's ``__main__.main`` (what ``python -m`` runs)."""
    imported = importlib.import_module(module)
    if hasattr(imported, "__path__"):  # a package: python -m runs its __main__
        imported = importlib.import_module(f"{module}.__main__")
    return imported.main


COMMANDS = _shell_commands()


def test_the_readme_runs_every_recipe_and_module_it_names():
    programs = {command[0] for command in COMMANDS}
    assert {"recipes/two_stage.py", "recipes/predict.py", "-m ltmvo.evaluation"} <= programs


@pytest.mark.parametrize("command", COMMANDS, ids=[" ".join(c)[:60] for c in COMMANDS])
def test_every_flag_of_a_readme_command_is_one_its_parser_takes(command, capsys):
    text = _help(command[0], capsys)
    flags = {word.split("=")[0] for word in command[1:] if word.startswith("--")}
    unknown = sorted(
        flag for flag in flags if not re.search(rf"(^|[\s,\[]){re.escape(flag)}(?=[\s,=\]]|$)", text, re.M)
    )
    assert unknown == [], f"{' '.join(command)}: not in --help: {unknown}"
