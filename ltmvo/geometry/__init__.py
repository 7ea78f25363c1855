"""Geometry: SE(3) operations (:mod:`~ltmvo.geometry.se3`) and the pinhole camera with depth-based
warping (:mod:`~ltmvo.geometry.camera`). Both work on plain batched tensors."""

from ltmvo.geometry import camera, se3

__all__ = ["camera", "se3"]
