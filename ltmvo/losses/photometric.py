"""Photometric losses: SSIM, the per-pixel error rho, and the per-pixel minimum with auto-masking.

These are Monodepth2's appearance losses (Godard et al., ICCV 2019), which the paper's L_A and
L_{A,abs} build on: rho(I, I') = alpha (1 - SSIM(I, I'))/2 + (1 - alpha) |I - I'|^p, averaged over
channels. Images are float tensors in [0, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F

from ltmvo.errors import ShapeError, check_shape

__all__ = ["identity_errors", "min_reprojection", "photometric_error", "ssim"]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
# Magnitude of the tie-breaking noise added to identity errors (Monodepth2's 1e-5).
IDENTITY_NOISE = 1e-5


def _check_same(x: torch.Tensor, y: torch.Tensor, x_name: str, y_name: str) -> None:
    check_shape(x, ["B", "C", "H", "W"], x_name)
    check_shape(y, ["B", "C", "H", "W"], y_name)
    if x.shape != y.shape:
        raise ShapeError(f"{y_name}: expected the shape of {x_name} {list(x.shape)}, got {list(y.shape)}")


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """SSIM index map with a 3x3 box window and reflection padding (Monodepth2's SSIM).

    Local means, (biased) variances and covariance come from a 3x3 mean filter (kornia's
    ``box_blur`` with reflection borders, computed as separable sums) on the reflection-padded images, so the output keeps the input size; C1 = 0.01^2, C2 = 0.03^2
    (dynamic range 1). kornia's own ``metrics.ssim`` uses a Gaussian window and differs.

    Args:
        x: ``[B, C, H, W]`` image in [0, 1].
        y: ``[B, C, H, W]`` image in [0, 1].

    Returns:
        ``[B, C, H, W]`` SSIM index per pixel and channel, in [-1, 1]; 1 where the 3x3
        neighbourhoods agree.

    Example:
        >>> x = torch.rand(1, 3, 8, 8)
        >>> bool(torch.allclose(ssim(x, x), torch.ones(1, 3, 8, 8)))
        True
    """
    _check_same(x, y, "x", "y")

    # The five local statistics in one pass: a 3x3 mean of the reflection-padded stack, as
    # separable shifted sums. This is kornia's box_blur(t, 3, border_type="reflect") exactly
    # (tested) and several times faster on the CPU, where SSIM dominates a training step.
    c = x.shape[1]
    padded = F.pad(torch.cat([x, y, x * x, y * y, x * y], 1), (1, 1, 1, 1), mode="reflect")
    rows = padded[..., :-2] + padded[..., 1:-1] + padded[..., 2:]
    stats = (rows[..., :-2, :] + rows[..., 1:-1, :] + rows[..., 2:, :]) / 9.0
    mu_x, mu_y, xx, yy, xy = stats.split(c, dim=1)
    sigma_x = xx - mu_x * mu_x
    sigma_y = yy - mu_y * mu_y
    sigma_xy = xy - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return numerator / denominator


def photometric_error(
    pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85, norm: Literal["l1", "l2"] = "l1"
) -> torch.Tensor:
    """Per-pixel photometric error rho = alpha clamp((1 - SSIM)/2, 0, 1) + (1 - alpha) |pred - target|^p.

    Both terms are averaged over channels; p = 1 for ``"l1"`` (Monodepth2), 2 for ``"l2"`` (the
    paper's "L2 and SSIM").

    Args:
        pred: ``[B, C, H, W]`` synthesised image in [0, 1].
        target: ``[B, C, H, W]`` target image in [0, 1].
        alpha: weight of the SSIM term, in [0, 1].
        norm: ``"l1"`` or ``"l2"``, the pixel term's exponent.

    Returns:
        ``[B, 1, H, W]`` non-negative error; 0 where the images agree.

    Example:
        >>> x = torch.rand(2, 3, 8, 8)
        >>> photometric_error(x, x).abs().max().item()
        0.0
    """
    _check_same(pred, target, "pred", "target")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha: expected a weight in [0, 1], got {alpha!r}")
    diff = (pred - target).abs()
    if norm == "l1":
        pixel = diff
    elif norm == "l2":
        pixel = diff * diff
    else:
        raise ValueError(f"norm: expected 'l1' or 'l2', got {norm!r}")
    ssim_term = ((1.0 - ssim(pred, target)) * 0.5).clamp(0.0, 1.0)
    return alpha * ssim_term.mean(1, keepdim=True) + (1.0 - alpha) * pixel.mean(1, keepdim=True)


def identity_errors(
    target: torch.Tensor,
    identity: Sequence[torch.Tensor],
    alpha: float = 0.85,
    norm: Literal["l1", "l2"] = "l1",
    *,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """The auto-mask's competitors: errors of the unwarped sources, with tie-breaking noise.

    Ties are broken by subtracting |n| * 1e-5, n ~ N(0, 1), so that where an identity source equals
    the target it always wins, even against a perfect warp. Computed without gradient (a constant of
    the loss); they do not depend on depth or pose, so a multi-scale loss computes them once.

    Args:
        target: ``[B, 3, H, W]`` target image I_t.
        identity: the unwarped sources, each ``[B, 3, H, W]``; at least one.
        alpha: SSIM weight of :func:`photometric_error`.
        norm: ``"l1"`` or ``"l2"``.
        generator: random generator for the noise (on the device of ``target``).

    Returns:
        ``[B, S, H, W]`` one error map per source.
    """
    identity = list(identity)
    if not identity:
        raise ValueError("identity: expected at least one source (or None), got an empty list")
    for i, s in enumerate(identity):
        _check_same(target, s, "target", f"identity[{i}]")
    with torch.no_grad():
        errors = torch.cat([photometric_error(s, target, alpha, norm) for s in identity], dim=1)
        noise = torch.randn(errors.shape, generator=generator, device=errors.device, dtype=errors.dtype)
        return errors - IDENTITY_NOISE * noise.abs()


def min_reprojection(
    target: torch.Tensor,
    warped: Sequence[torch.Tensor],
    identity: Sequence[torch.Tensor] | torch.Tensor | None = None,
    alpha: float = 0.85,
    norm: Literal["l1", "l2"] = "l1",
    *,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum reprojection error with Monodepth2's auto-masking.

    The error of every warped source competes per pixel; with ``identity`` (the same sources,
    unwarped) their errors compete too (see :func:`identity_errors`), so a pixel whose unwarped
    source already explains the target (static camera, objects moving with it, textureless regions)
    takes the identity error, a constant with no gradient: it is masked out.

    Args:
        target: ``[B, 3, H, W]`` target image I_t.
        warped: the sources warped into the target view, each ``[B, 3, H, W]``; at least one.
        identity: the unwarped sources, each ``[B, 3, H, W]``, or their precomputed
            :func:`identity_errors` ``[B, S, H, W]``, or ``None`` for no auto-masking.
        alpha: SSIM weight of :func:`photometric_error`.
        norm: ``"l1"`` or ``"l2"``, see :func:`photometric_error`.
        generator: random generator for the tie-breaking noise (on the device of ``target``), for
            reproducible results; ``None`` uses torch's global generator.

    Returns:
        ``(loss_map, automask)``: ``[B, 1, H, W]`` the per-pixel minimum error (average it for the
        loss, as Monodepth2 does), and ``[B, 1, H, W]`` bool, true where a warped source wins
        (all true without ``identity``).

    Example:
        >>> t = torch.rand(1, 3, 8, 8)
        >>> loss, mask = min_reprojection(t, [torch.rand(1, 3, 8, 8)], [t])
        >>> bool(mask.any())  # the unwarped source equals the target: every pixel is masked
        False
    """
    warped = list(warped)
    if not warped:
        raise ValueError("warped: expected at least one warped source, got none")
    for i, w in enumerate(warped):
        _check_same(target, w, "target", f"warped[{i}]")
    reprojection = torch.cat([photometric_error(w, target, alpha, norm) for w in warped], dim=1)
    if identity is None:
        loss_map = reprojection.min(dim=1, keepdim=True).values
        return loss_map, torch.ones_like(loss_map, dtype=torch.bool)
    if isinstance(identity, torch.Tensor):
        check_shape(identity, [target.shape[0], "S", *target.shape[-2:]], "identity")
        identity_error = identity
    else:
        identity_error = identity_errors(target, identity, alpha, norm, generator=generator)
    # Identity errors come first, so an exact tie also goes to the identity.
    loss_map, index = torch.cat([identity_error, reprojection], dim=1).min(dim=1, keepdim=True)
    return loss_map, index >= identity_error.shape[1]
