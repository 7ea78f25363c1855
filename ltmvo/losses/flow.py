"""Optical-flow losses as FlowNetPytorch's ``multiscaleloss.py`` defines them.

The end-point error (EPE) of a flow is the Euclidean distance between predicted and true (u, v)
at a pixel. FlowNet-S is trained on the sum of its five predictions' EPEs, each against the target
area-averaged to that prediction's size, weighted 0.005, 0.01, 0.02, 0.08, 0.32 from flow2 (finest)
to flow6 (coarsest); the predictions are flow / ``div_flow`` in pixels of the input at every scale,
so the target is divided by ``div_flow`` (20) and not rescaled. As FlowNetPytorch, each scale's EPE
is summed over pixels and averaged over the batch.

Masking is optional: by default every pixel counts, as FlowNetPytorch on FlyingChairs (whose flow
is defined at occluded pixels too: the occluded surface's motion). With ``valid``, the target at a
coarse pixel is the mean over the valid pixels it covers, and its EPE is weighted by their share,
so invalid pixels count nowhere.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from ltmvo.errors import ShapeError, check_shape

__all__ = ["MULTISCALE_WEIGHTS", "end_point_error", "multiscale_epe"]

MULTISCALE_WEIGHTS = (0.005, 0.01, 0.02, 0.08, 0.32)
"""FlowNet's weights of flow2 ... flow6."""


def end_point_error(flow: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Mean EPE in pixels over the batch (and the ``valid`` pixels).

    Args:
        flow: ``[B, 2, H, W]`` predicted (u, v) in pixels.
        target: ``[B, 2, H, W]`` true flow.
        valid: optional ``[B, 1, H, W]`` bool, the pixels that count.

    Returns:
        scalar: the mean Euclidean distance (0 when ``valid`` selects no pixel).

    Example:
        >>> end_point_error(torch.zeros(1, 2, 4, 4), torch.full((1, 2, 4, 4), 3.0))
        tensor(4.2426)
    """
    check_shape(flow, ["B", 2, "H", "W"], "flow")
    _same_shape(target, flow, "target", "flow")
    distance = torch.linalg.vector_norm(flow - target, dim=1)
    if valid is None:
        return distance.mean()
    check_shape(valid, [flow.shape[0], 1, *flow.shape[2:]], "valid")
    mask = valid[:, 0]
    return distance[mask].mean() if mask.any() else distance.new_zeros(())


def multiscale_epe(
    flows: Sequence[torch.Tensor],
    target: torch.Tensor,
    *,
    weights: Sequence[float] = MULTISCALE_WEIGHTS,
    div_flow: float = 20.0,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """FlowNet's training loss: weighted per-scale EPE sums, averaged over the batch.

    Args:
        flows: ``[flow2, ..., flow6]``, each ``[B, 2, h_k, w_k]``, network outputs (flow / ``div_flow``).
        target: ``[B, 2, H, W]`` true flow in pixels.
        weights: one per prediction.
        div_flow: the factor the network's outputs are divided by (FlowNetPytorch: 20).
        valid: optional ``[B, 1, H, W]`` bool; pixels outside it do not count.

    Returns:
        scalar loss.

    Example:
        >>> target = torch.ones(2, 2, 64, 64)  # every pixel moves by (1, 1)
        >>> zero = [torch.zeros(2, 2, 64 // 2**k, 64 // 2**k) for k in range(2, 7)]  # flow2 ... flow6
        >>> round(multiscale_epe(zero, target).item(), 4)  # sum_k weight_k * pixels_k * sqrt(2) / 20
        0.2036
    """
    check_shape(target, ["B", 2, "H", "W"], "target")
    if len(flows) != len(weights):
        raise ValueError(f"flows: expected {len(weights)} predictions (one per weight), got {len(flows)}")
    if valid is not None:
        check_shape(valid, [target.shape[0], 1, *target.shape[2:]], "valid")
    scaled = target / div_flow
    mask = None if valid is None else valid.to(target.dtype)
    loss = target.new_zeros(())
    for k, (flow, weight) in enumerate(zip(flows, weights, strict=True)):
        check_shape(flow, [target.shape[0], 2, "h", "w"], f"flows[{k}]")
        size = flow.shape[2:]
        if valid is None:
            distance = torch.linalg.vector_norm(flow - F.interpolate(scaled, size, mode="area"), dim=1)
        else:
            coverage = F.interpolate(mask, size, mode="area")
            expected = F.interpolate(scaled * mask, size, mode="area") / coverage.clamp_min(1e-6)
            distance = torch.linalg.vector_norm(flow - expected, dim=1) * coverage[:, 0]
        loss = loss + weight * distance.sum() / target.shape[0]
    return loss


def _same_shape(tensor: torch.Tensor, reference: torch.Tensor, name: str, reference_name: str) -> None:
    if tensor.shape != reference.shape:
        raise ShapeError(
            f"{name}: expected the shape of {reference_name}, {list(reference.shape)}, got {list(tensor.shape)}"
        )
