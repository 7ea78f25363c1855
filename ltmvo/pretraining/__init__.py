"""Pretraining of the pose encoder: FlowNet-S on procedurally generated optical flow.

The paper starts PEnc from FlowNet-S trained on FlyingChairs; here the pairs are generated
in-process (:mod:`~ltmvo.pretraining.flying_shapes`), FlowNet-S is trained on them as FlowNetPytorch
trains it (:mod:`~ltmvo.pretraining.train`), and the checkpoint, in FlowNetPytorch's layout, starts
a VO model's pose encoder (:func:`~ltmvo.pretraining.checkpoint.load_pose_init`).
"""

from ltmvo.pretraining.checkpoint import checkpoint_metadata, load_pose_init, save_pretrained
from ltmvo.pretraining.flying_shapes import GENERATOR_VERSION, FlowPair, FlyingShapes
from ltmvo.pretraining.train import (
    PROCEDURAL,
    PretrainResult,
    cached_pretrained_encoder,
    held_out_epe,
    pretrain_flownet,
    resolve_pose_init,
)

__all__ = [
    "GENERATOR_VERSION",
    "PROCEDURAL",
    "FlowPair",
    "FlyingShapes",
    "PretrainResult",
    "cached_pretrained_encoder",
    "checkpoint_metadata",
    "held_out_epe",
    "load_pose_init",
    "pretrain_flownet",
    "resolve_pose_init",
    "save_pretrained",
]
