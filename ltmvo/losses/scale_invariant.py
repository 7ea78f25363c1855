"""The scale-invariant log-depth loss of Eigen et al. (NIPS 2014), for supervised depth.

With g = log d_pred - log d_true over the valid pixels of one image,
L = mean(g^2) - lambda mean(g)^2: lambda = 1 ignores a global scale of the prediction, lambda = 0
is the squared log error, and between them (Eigen et al. use 0.5, BTS 0.85) the loss is mostly about
the depth's shape while it still pulls the prediction's scale towards the target's. Written by hand:
kornia has no depth-regression losses.
"""

from __future__ import annotations

import torch

from ltmvo.errors import ShapeError

__all__ = ["scale_invariant_log_loss"]


def scale_invariant_log_loss(
    depth: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, variance_focus: float = 0.85
) -> torch.Tensor:
    """Mean over the images of mean(g^2) - ``variance_focus`` mean(g)^2, g = log depth - log target.

    Args:
        depth: ``[B, 1, H, W]`` predicted depth, > 0.
        target: ``[B, 1, H, W]`` true depth (any value where not valid).
        valid: ``[B, 1, H, W]`` bool, the pixels that count; every image needs at least one.
        variance_focus: lambda in [0, 1].

    Returns:
        the scalar loss.

    Example:
        >>> d = torch.rand(2, 1, 4, 4) + 0.5
        >>> float(scale_invariant_log_loss(3 * d, d, torch.ones_like(d, dtype=torch.bool), 1.0)) < 1e-6
        True
    """
    if depth.shape != target.shape or depth.shape != valid.shape or depth.ndim != 4 or depth.shape[1] != 1:
        raise ShapeError(
            f"depth, target, valid: expected equal [B, 1, H, W] shapes, got {list(depth.shape)}, "
            f"{list(target.shape)}, {list(valid.shape)}"
        )
    if not 0.0 <= variance_focus <= 1.0:
        raise ValueError(f"variance_focus: expected a value in [0, 1], got {variance_focus}")
    mask = valid.to(depth.dtype)
    count = mask.sum(dim=(1, 2, 3))
    if bool((count == 0).any()):
        raise ValueError("valid: an image has no valid pixel")
    g = (torch.log(depth) - torch.log(torch.where(valid, target, torch.ones_like(target)))) * mask
    mean = g.sum(dim=(1, 2, 3)) / count
    mean_square = (g * g).sum(dim=(1, 2, 3)) / count
    return (mean_square - variance_focus * mean * mean).mean()
