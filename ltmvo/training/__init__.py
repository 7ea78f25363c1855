"""Training: stage 1 (:mod:`.stage1`), the stage-2 feature cache and stage 2, checkpoints, trainers.

The only part of ltmvo that imports Lightning. Submodules are imported on use, so that
``ltmvo.training.checkpoints`` (what the streaming agent needs) does not pull Lightning in.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Stage1System": "ltmvo.training.stage1",
    "build_trainer": "ltmvo.training.trainer",
    "CheckpointError": "ltmvo.training.checkpoints",
    "LoadedCheckpoint": "ltmvo.training.checkpoints",
    "save_checkpoint": "ltmvo.training.checkpoints",
    "load_checkpoint": "ltmvo.training.checkpoints",
    "load_model": "ltmvo.training.checkpoints",
    "state_dict_hash": "ltmvo.training.checkpoints",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ltmvo.training' has no attribute {name!r}")
