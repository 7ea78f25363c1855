"""Edge-aware smoothness of the disparity (the paper's L_S, as in Monodepth2)."""

from __future__ import annotations

import torch
from kornia.losses import inverse_depth_smoothness_loss

from ltmvo.errors import ShapeError, check_shape

__all__ = ["edge_aware_smoothness"]

# Keeps the normalisation finite for an all-zero disparity (Monodepth2's constant).
_MEAN_EPS = 1e-7


def edge_aware_smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """First-order edge-aware smoothness of the mean-normalised disparity.

    With d* = d / (mean_{H,W}(d) + 1e-7) per image (so the term cannot be lowered by shrinking the
    depth scale), L_S = mean(|dx d*| exp(-mean_c |dx I|)) + mean(|dy d*| exp(-mean_c |dy I|)),
    forward differences; computed by kornia's ``inverse_depth_smoothness_loss``.

    Args:
        disp: ``[B, 1, H, W]`` disparity (inverse depth), non-negative.
        image: ``[B, C, H, W]`` the image the disparity belongs to, in [0, 1], same size.

    Returns:
        scalar loss, >= 0; 0 for a constant disparity.

    Example:
        >>> float(edge_aware_smoothness(torch.ones(1, 1, 8, 8), torch.rand(1, 3, 8, 8)))
        0.0
    """
    check_shape(disp, ["B", 1, "H", "W"], "disp")
    check_shape(image, ["B", "C", "H", "W"], "image")
    if disp.shape[0] != image.shape[0] or disp.shape[-2:] != image.shape[-2:]:
        raise ShapeError(
            f"image: expected batch and size of disp {[disp.shape[0], *disp.shape[-2:]]}, "
            f"got {[image.shape[0], *image.shape[-2:]]}"
        )
    normalised = disp / (disp.mean(dim=(2, 3), keepdim=True) + _MEAN_EPS)
    return inverse_depth_smoothness_loss(normalised, image.to(disp.dtype))
