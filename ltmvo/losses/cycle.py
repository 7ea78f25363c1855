"""Cycle consistency between the two recurrent layers (the paper's L_P, eq. 9)."""

from __future__ import annotations

import torch

from ltmvo.errors import ShapeError, check_shape

__all__ = ["cycle_consistency"]


def cycle_consistency(T_abs: torch.Tensor, T_rel: torch.Tensor) -> torch.Tensor:
    """L_P = mean_{b,t} || T^_{0->t} - T^_{t-1->t} T^_{0->t-1} ||_F^2 over the top 3x4 block.

    The second layer's absolute poses must agree with chaining the first layer's relative pose onto
    the previous absolute pose (transitivity, a mini loop closure); T^_{0->0} = I, so the first term
    compares T^_{0->1} with T^_{0->1} of the first layer directly. Gradients reach both inputs.

    Args:
        T_abs: ``[B, N, 4, 4]`` with ``T_abs[:, k]`` = T^_{0->k+1} (second layer).
        T_rel: ``[B, N, 4, 4]`` with ``T_rel[:, k]`` = T^_{k->k+1} (first layer).

    Returns:
        scalar loss, >= 0; 0 on a consistent chain.

    Example:
        >>> rel = torch.eye(4).repeat(2, 3, 1, 1)
        >>> rel[..., 0, 3] = 1.0  # 1 m along x per step
        >>> absolute = torch.eye(4).repeat(2, 3, 1, 1)
        >>> absolute[..., 0, 3] = torch.tensor([1.0, 2.0, 3.0])
        >>> float(cycle_consistency(absolute, rel))
        0.0
    """
    check_shape(T_abs, ["B", "N", 4, 4], "T_abs")
    check_shape(T_rel, ["B", "N", 4, 4], "T_rel")
    if T_abs.shape != T_rel.shape:
        raise ShapeError(f"T_rel: expected the shape of T_abs {list(T_abs.shape)}, got {list(T_rel.shape)}")
    if T_abs.shape[1] == 0:
        raise ShapeError("T_abs: expected at least one pose (N >= 1), got N = 0")
    identity = torch.eye(4, dtype=T_abs.dtype, device=T_abs.device).expand(T_abs.shape[0], 1, 4, 4)
    previous = torch.cat([identity, T_abs[:, :-1]], dim=1)  # T^_{0->k}
    residual = (T_abs - T_rel @ previous)[..., :3, :]
    return (residual * residual).sum(dim=(-2, -1)).mean()
