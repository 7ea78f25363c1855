"""Geometry: SE(3) operations (:mod:`~ltmvo.geometry.se3`) and the pinhole camera with depth-based
warping (:mod:`~ltmvo.geometry.camera`), both on plain batched tensors; and SE(3) on one float64
numpy transform at a time (:mod:`~ltmvo.geometry.se3_numpy`), for per-frame pose arithmetic on the host."""

from ltmvo.geometry import camera, se3, se3_numpy

__all__ = ["camera", "se3", "se3_numpy"]
