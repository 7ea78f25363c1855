"""Geometry: SE(3) operations (:mod:`~ltmvo.geometry.se3`) and the pinhole camera with depth-based
warping (:mod:`~ltmvo.geometry.camera`), both on plain batched tensors; and SE(3) on one float64
numpy transform at a time (:mod:`~ltmvo.geometry.se3_numpy`), for per-frame pose arithmetic on the host.

The submodules are imported on first use, so numpy-only code (:mod:`~ltmvo.geometry.se3_numpy`, the
evaluation command line) does not pay for importing torch.
"""

import importlib
from typing import Any

__all__ = ["camera", "se3", "se3_numpy"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
