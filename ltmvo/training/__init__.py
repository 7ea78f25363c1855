"""Training: stage 1 (:mod:`.stage1`), the stage-2 feature cache and stage 2, the trainer.

The only part of ltmvo that imports Lightning. Import from the submodules (``ltmvo.training.stage1``,
``ltmvo.training.trainer``, ...); checkpoints, which inference reads too, are :mod:`ltmvo.checkpoints`.
"""
