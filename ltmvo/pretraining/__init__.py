"""Pretraining of the pose encoder and the depth net on procedurally generated data.

The paper starts PEnc from FlowNet-S trained on FlyingChairs; here the pairs are generated
in-process (:mod:`~ltmvo.pretraining.flying_shapes`), FlowNet-S is trained on them as FlowNetPytorch
trains it (:mod:`~ltmvo.pretraining.train`), and the checkpoint, in FlowNetPytorch's layout, starts
a VO model's pose encoder (:func:`~ltmvo.pretraining.checkpoint.load_pose_init`).

The paper starts DEnc from an ImageNet-trained ResNet-18; here the depth net (DEnc and its decoder)
learns the exact depth of generated primitive scenes (:mod:`~ltmvo.pretraining.primitive_scenes`,
:mod:`~ltmvo.pretraining.depth_train`), and the checkpoint starts a VO model's depth net
(:func:`~ltmvo.pretraining.depth_checkpoint.load_depth_init`). Both are cached on disk
(:mod:`~ltmvo.pretraining.cache`).
"""

from ltmvo.pretraining.checkpoint import checkpoint_metadata, load_pose_init, save_pretrained
from ltmvo.pretraining.depth_checkpoint import load_depth_init, save_pretrained_depth
from ltmvo.pretraining.depth_train import (
    DepthPretrainResult,
    cached_pretrained_depth,
    pretrain_depth_net,
    resolve_depth_init,
)
from ltmvo.pretraining.flying_shapes import GENERATOR_VERSION, FlowPair, FlyingShapes
from ltmvo.pretraining.primitive_scenes import DepthSample, PrimitiveScenes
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
    "DepthPretrainResult",
    "DepthSample",
    "FlowPair",
    "FlyingShapes",
    "PretrainResult",
    "PrimitiveScenes",
    "cached_pretrained_depth",
    "cached_pretrained_encoder",
    "checkpoint_metadata",
    "held_out_epe",
    "load_depth_init",
    "load_pose_init",
    "pretrain_depth_net",
    "pretrain_flownet",
    "resolve_depth_init",
    "resolve_pose_init",
    "save_pretrained",
    "save_pretrained_depth",
]
