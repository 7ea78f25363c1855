"""The paper's optimiser: Adam with one step decay of the learning rate (both stages)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch

__all__ = ["adam_with_step_decay"]


def adam_with_step_decay(
    parameters: Iterable[torch.nn.Parameter], lr: float, drop_epoch: int | None, drop_factor: float
) -> dict[str, Any]:
    """Lightning's ``configure_optimizers`` answer: Adam at ``lr``, times ``drop_factor`` after
    ``drop_epoch`` epochs (the paper: 5e-5, then 5e-6 after 15 epochs); None keeps it constant.

    Adam runs fused (one kernel for all parameters) on the CPU and CUDA: the same update as the
    per-parameter loop, in less time (RESULTS.md, "Measurements behind implementation choices")."""
    parameters = list(parameters)
    fused = bool(parameters) and all(p.device.type in ("cpu", "cuda") for p in parameters)
    optimizer = torch.optim.Adam(parameters, lr=lr, fused=fused)
    milestones = [] if drop_epoch is None else [drop_epoch]
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=milestones, gamma=drop_factor)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}
