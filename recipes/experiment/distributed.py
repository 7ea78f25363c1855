"""Which process of a multi-process (DDP) run this is, and waiting for the others.

Lightning's DDP launcher re-runs the recipe script once per device, so every line of a recipe runs
in every process; the training stages are shared (Lightning synchronises them), the steps between
and after them are not. The pipeline uses these helpers so that

- rank 0 alone writes a stage's ltmvo checkpoint, and the other ranks wait for it before reading it;
- the feature cache is extracted by all ranks, each its share of the sequences, and stage 2 starts
  once every share is written;
- evaluation and the report run on rank 0 only.

The rank comes from ``torch.distributed`` when a process group exists (Lightning keeps it after
``fit`` until the process exits); a single-process run is rank 0 of 1.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist

from ltmvo.errors import ArgumentError

__all__ = ["is_global_zero", "process_device", "rank_and_world_size", "wait_for_all_ranks"]


def rank_and_world_size() -> tuple[int, int]:
    """``(rank, world_size)`` of this process; ``(0, 1)`` outside a process group."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_global_zero() -> bool:
    """Whether this process is rank 0 (the one that writes checkpoints, metrics and plots)."""
    return rank_and_world_size()[0] == 0


def wait_for_all_ranks() -> None:
    """A barrier across the process group; returns at once in a single-process run."""
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def process_device(accelerator: str) -> torch.device:
    """The device this process runs inference on for ``--accelerator``.

    ``gpu``/``cuda`` (or ``auto`` with CUDA present) pick this process's local GPU (``LOCAL_RANK``,
    set by Lightning's launcher), anything else the CPU.

    Raises:
        ArgumentError: ``accelerator`` asks for a GPU and CUDA is not available (an
            :class:`~ltmvo.errors.LtmvoError` and a ``ValueError``).
    """
    name = str(accelerator).lower()
    wants_gpu = name in ("gpu", "cuda") or (name == "auto" and torch.cuda.is_available())
    if not wants_gpu:
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ArgumentError(f"--accelerator {accelerator}: CUDA is not available on this machine")
    return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)) % torch.cuda.device_count())
