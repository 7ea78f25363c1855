"""Flushing denormal floats to zero on the CPU while training."""

from __future__ import annotations

import torch

__all__ = ["flush_denormals"]


def flush_denormals() -> None:
    """Make the CPU treat denormal floats (below 1.2e-38 in float32) as zero, process-wide.

    Gradients of a network trained from scratch underflow into that range, and x86 cores take a
    slow path for each denormal operand: a stage-1 step at the paper's size on a CPU took 54 s with
    them and 33 s without, measured interleaved. Values that small change no loss or update
    beyond rounding. CUDA kernels flush them already; ``torch.set_flush_denormal`` is a no-op where
    the CPU lacks the instructions.
    """
    torch.set_flush_denormal(True)
