"""The recipe steps between and after the training stages in a two-process (DDP-like) run.

Lightning's DDP launcher runs the whole recipe in every process; these tests start two gloo
processes by hand and run the pipeline's feature-cache step and the report functions in both.
"""

from __future__ import annotations

import pytest

from recipes.experiment.cli import TrainerOptions
from recipes.experiment.distributed import is_global_zero, process_device, rank_and_world_size, wait_for_all_ranks

_SCRIPT = """
import json
import socket
import sys
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

import recipes.experiment.pipeline as pipeline
from recipes.experiment.cli import TrainerOptions
from recipes.experiment.report import evaluate_geometric, evaluate_model, write_report
from envs.sources.synthetic import SyntheticSource
from ltmvo.config import experiment_preset
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.cache_reader import FeatureCache
from ltmvo.checkpoints import save_checkpoint


def worker(rank, out, port):
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    torch.set_num_threads(1)
    config = experiment_preset("two_stage", "smoke")
    sources = [SyntheticSource(seed, 13, config.data.height, config.data.width) for seed in (0, 1, 2)]
    written = []
    extract = pipeline.extract

    def recording_extract(*args, **kwargs):
        dirs = extract(*args, **kwargs)
        written.extend(p.name for p in dirs)
        return dirs

    pipeline.extract = recording_extract
    cache = pipeline.run_feature_cache(out / "stage1.pt", config, sources, out, TrainerOptions(quiet=True))
    complete = sorted(FeatureCache(cache).sequences)  # every rank's share is there once it returns
    report_dir = out / f"report{rank}"
    results = evaluate_model(out / "stage1.pt", sources[:1], "two_stage", quiet=True)
    results += evaluate_geometric(sources[:1], quiet=True)
    metrics = write_report(report_dir, results, primary="two_stage")
    files = sorted(str(p.relative_to(report_dir)) for p in report_dir.rglob("*")) if report_dir.exists() else []
    Path(out, f"rank{rank}.json").write_text(json.dumps(
        {"written": written, "complete": complete, "results": [r.method for r in results],
         "metrics": sorted(metrics), "files": files}))
    dist.destroy_process_group()


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.mkdir(parents=True)
    config = experiment_preset("two_stage", "smoke")
    torch.manual_seed(0)
    save_checkpoint(out / "stage1.pt", VOModel.from_config(config.model), config, stage=1)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(worker, args=(out, port), nprocs=2)
"""


# in the default run: rank 0 alone writes (tests/recipes/experiment/test_report_writes.py) and DDP
# stage 1 on two processes (tests/training/test_stage1.py)
@pytest.mark.slow
def test_two_ranks_share_the_cache_extraction_and_only_rank_0_evaluates_and_writes(two_rank_script):
    ranks, _ = two_rank_script(_SCRIPT)
    names = ["synthetic-000", "synthetic-001", "synthetic-002"]
    assert ranks[0]["written"] == ["synthetic-000", "synthetic-002"] and ranks[1]["written"] == ["synthetic-001"]
    assert ranks[0]["complete"] == ranks[1]["complete"] == names
    assert ranks[0]["results"] == ["two_stage", "geometric_baseline"] and ranks[0]["metrics"] == ["synthetic-000"]
    assert "metrics.json" in ranks[0]["files"] and "plots/synthetic-000.png" in ranks[0]["files"]
    assert ranks[1]["results"] == [] and ranks[1]["metrics"] == [] and ranks[1]["files"] == []


def test_a_single_process_is_rank_0_of_1_on_the_cpu():
    assert rank_and_world_size() == (0, 1) and is_global_zero()
    wait_for_all_ranks()  # no process group: returns at once
    assert process_device("cpu").type == "cpu" and TrainerOptions(accelerator="cpu").device.type == "cpu"


def test_asking_for_a_gpu_without_cuda_names_the_option():
    import pytest
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match="--accelerator gpu: CUDA is not available"):
        process_device("gpu")
