"""Flushing denormal floats to zero on the CPU while training."""

from __future__ import annotations

import torch

__all__ = ["denormals_flushed", "flush_denormals"]

# a float32 denormal: a CPU that flushes them reads it as zero
_DENORMAL = 1e-39


def denormals_flushed() -> bool:
    """Whether the CPU now treats denormal float32 operands as zero (``torch.set_flush_denormal``)."""
    return float(torch.tensor([_DENORMAL]) * 1.0) == 0.0


def flush_denormals(enabled: bool = True) -> bool:
    """Make the CPU treat denormal floats (below 1.2e-38 in float32) as zero, or not, process-wide.

    Gradients of a network trained from scratch underflow into that range, and x86 cores take a
    slow path for each denormal operand; flushing them made a stage-1 step at the tiny preset 6 %
    faster in an interleaved comparison. Values that small change no loss or update beyond
    rounding. CUDA kernels are not affected; ``torch.set_flush_denormal`` is a no-op where the CPU
    lacks the instructions. The training systems flush in ``on_fit_start`` and restore the earlier
    state in ``teardown``, since the setting outlives the run in the process (hypothesis, for one,
    refuses to run with it).

    Returns:
        the state before the call, for restoring it.
    """
    before = denormals_flushed()
    torch.set_flush_denormal(enabled)
    return before
