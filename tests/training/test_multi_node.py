"""Two "nodes" on this machine: two torchrun launches over 127.0.0.1 (gloo, one CPU process each)
train a smoke stage 1 together through build_trainer's ``num_nodes``; --num-nodes reaches it."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest

from ltmvo.config import experiment_preset
from ltmvo.training.trainer import build_trainer
from recipes.experiment.cli import parse_recipe_args, recipe_parser
from tests.helpers import ROOT


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# in the default run: the same script on two devices of one node (tests/training/test_stage1.py)
@pytest.mark.slow
def test_two_nodes_over_localhost_train_one_stage_1_with_the_same_weights(tmp_path, ddp_stage1_script):
    script, out = tmp_path / "node.py", tmp_path / "run"
    script.write_text(textwrap.dedent(ddp_stage1_script))
    port = _free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(ROOT)}
    nodes = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "torch.distributed.run",
                "--nnodes",
                "2",
                "--nproc-per-node",
                "1",
                "--node-rank",
                str(node),
                "--master-addr",
                "127.0.0.1",
                "--master-port",
                str(port),
                str(script),
                str(out),
            ],  # fmt: skip
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for node in (0, 1)
    ]
    try:
        outputs = [node.communicate(timeout=300) for node in nodes]
    finally:
        for node in nodes:
            node.kill()
    for node, (_, err) in zip(nodes, outputs):
        assert node.returncode == 0, err[-3000:]
    reports = [json.loads((out / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [(r["global_rank"], r["node_rank"]) for r in reports] == [(0, 0), (1, 1)]  # one rank per node
    assert all(r["num_nodes"] == 2 and r["world_size"] == 2 and r["backend"] == "gloo" for r in reports)
    assert [r["distributed"] for r in reports] == [[0, 2], [1, 2]]  # the feature cache splits over both
    seen = [set(r["seen"]) for r in reports]
    assert not seen[0] & seen[1] and seen[0] | seen[1] == {0, 1, 2, 3}  # each node its share of the data
    assert reports[0]["initial"] == reports[1]["initial"]
    assert reports[0]["parameters"] == reports[1]["parameters"] != reports[0]["initial"]  # all-reduced steps


def test_num_nodes_goes_from_the_command_line_to_lightning(tmp_path, capsys):
    argv = ["--preset", "smoke", "--out", str(tmp_path / "D"), "--num-nodes", "4", "--strategy", "ddp"]
    args, _ = parse_recipe_args(recipe_parser("t"), "baseline", argv)
    assert args.trainer.num_nodes == 4 and args.trainer.as_kwargs()["num_nodes"] == 4
    trainer = build_trainer(experiment_preset("baseline", "smoke"), tmp_path / "T", accelerator="cpu", num_nodes=3,
                            strategy="ddp", quiet=True, logger=False)  # fmt: skip
    assert trainer.num_nodes == 3
    with pytest.raises(SystemExit) as stopped:
        parse_recipe_args(recipe_parser("t"), "baseline", ["--preset", "smoke", "--num-nodes", "0"])
    assert stopped.value.code == 2
    assert "--num-nodes: expected a positive number of machines, got 0" in capsys.readouterr().err
