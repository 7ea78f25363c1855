"""Photometric losses: SSIM, the per-pixel error rho, and the per-pixel minimum with auto-masking.

These are Monodepth2's appearance losses (Godard et al., ICCV 2019), which the paper's L_A and
L_{A,abs} build on: rho(I, I') = alpha (1 - SSIM(I, I'))/2 + (1 - alpha) |I - I'|^p, averaged over
channels. Images are float tensors in [0, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch

from ltmvo.errors import ShapeError, check_shape

__all__ = ["identity_errors", "min_reprojection", "photometric_error", "ssim"]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
# Magnitude of the tie-breaking noise added to identity errors (Monodepth2's 1e-5).
IDENTITY_NOISE = 1e-5
# Images per photometric call where a batch is split up (here and in ltmvo.losses.objectives):
# the CPU is bound by memory traffic, and the statistics of 8 images at 64 x 128 stay in the cache
# where those of 32 do not.
PHOTOMETRIC_CHUNK = 8


def _check_same(x: torch.Tensor, y: torch.Tensor, x_name: str, y_name: str, *, broadcast: bool = False) -> None:
    """Same ``[B, C, H, W]`` shapes; with ``broadcast``, ``y`` may also have batch 1."""
    check_shape(x, ["B", "C", "H", "W"], x_name)
    check_shape(y, ["B", "C", "H", "W"], y_name)
    if x.shape != y.shape and not (broadcast and y.shape[0] == 1 and x.shape[1:] == y.shape[1:]):
        expected = f"{list(x.shape)}" + (" (or batch 1)" if broadcast else "")
        raise ShapeError(f"{y_name}: expected the shape of {x_name} {expected}, got {list(y.shape)}")


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """SSIM index map with a 3x3 box window and reflection padding (Monodepth2's SSIM).

    Local means, (biased) variances and covariance come from a 3x3 mean filter (kornia's
    ``box_blur`` with reflection borders) on the reflection-padded images, so the output keeps the
    input size; C1 = 0.01^2, C2 = 0.03^2 (dynamic range 1). kornia's own ``metrics.ssim`` uses a
    Gaussian window and differs.

    The gradient is written out by hand (:class:`_SSIM`): autograd through the filter's shifted
    sums kept fifteen image-sized intermediates per call and took most of a CPU training step.

    Args:
        x: ``[B, C, H, W]`` image in [0, 1], or ``[1, C, H, W]``: one image compared with every
            image of ``y`` (its statistics are computed once).
        y: ``[B, C, H, W]`` image in [0, 1].

    Returns:
        ``[B, C, H, W]`` SSIM index per pixel and channel, in [-1, 1]; 1 where the 3x3
        neighbourhoods agree. Symmetric: ``ssim(x, y) == ssim(y, x)`` exactly.

    Example:
        >>> x = torch.rand(1, 3, 8, 8)
        >>> bool(torch.allclose(ssim(x, x), torch.ones(1, 3, 8, 8)))
        True
    """
    _check_same(y, x, "y", "x", broadcast=True)
    return _SSIM.apply(x, y)


def _reflect_border(padded: torch.Tensor) -> torch.Tensor:
    """Fill the one-pixel frame of ``padded`` (``[..., H+2, W+2]``) by reflection of its interior."""
    padded[..., 1:-1, 0] = padded[..., 1:-1, 2]
    padded[..., 1:-1, -1] = padded[..., 1:-1, -3]
    padded[..., 0, :] = padded[..., 2, :]
    padded[..., -1, :] = padded[..., -3, :]
    return padded


def _box_filled(padded: torch.Tensor) -> torch.Tensor:
    """3x3 means of ``padded``'s interior once its frame is reflected (``[..., H+2, W+2]`` -> ``[..., H, W]``),
    as separable shifted sums, several times faster on the CPU than a convolution or a pooling."""
    padded = _reflect_border(padded)
    rows = padded[..., :-2] + padded[..., 1:-1]
    rows += padded[..., 2:]
    out = rows[..., :-2, :] + rows[..., 1:-1, :]
    out += rows[..., 2:, :]
    return out.div_(9.0)


def _stack_padded(
    template: torch.Tensor, count: int, margin: int, *, zero: bool
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """A ``[B, count C, H + 2 margin, W + 2 margin]`` buffer and the interior view of each of its
    ``count`` channel groups, to be written in place of a concatenation and a padding."""
    b, c, h, w = template.shape
    shape = (b, count * c, h + 2 * margin, w + 2 * margin)
    buffer = template.new_zeros(shape) if zero else template.new_empty(shape)
    inside = buffer[..., margin : margin + h, margin : margin + w]
    return buffer, list(inside.split(c, 1))


def _box_adjoint(g: torch.Tensor) -> torch.Tensor:
    """The transpose of :func:`_box_filled` on ``g`` given inside a zero frame of 2 pixels
    (``[..., H+4, W+4]`` -> ``[..., H, W]``): spread each value over its 3x3 window, then fold the
    reflected border rows and columns back onto the pixels they copy (rows/columns 1 and -2 of the
    image, 2 and -3 of the padded grid)."""
    rows = g[..., :-2] + g[..., 1:-1]
    rows += g[..., 2:]
    spread = rows[..., :-2, :] + rows[..., 1:-1, :]  # [..., H+2, W+2]
    spread += rows[..., 2:, :]
    spread[..., 2] += spread[..., 0]
    spread[..., -3] += spread[..., -1]
    spread[..., 2, :] += spread[..., 0, :]
    spread[..., -3, :] += spread[..., -1, :]
    return spread[..., 1:-1, 1:-1].div(9.0)


def _ssim_forward(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    """SSIM = A1 A2 / (D1 D2), A1 = 2 mu_x mu_y + C1, A2 = 2 s_xy + C2, D1 = mu_x^2 + mu_y^2 + C1,
    D2 = s_x + s_y + C2, without autograd; returns the index and what :func:`_ssim_backward` needs.
    In place wherever a value is not needed again: on a CPU this is bound by memory traffic."""
    c = x.shape[1]
    # the statistics' inputs are written straight into one reflection-padded buffer
    if x.shape[0] == y.shape[0]:
        padded, (x_, y_, xx_, yy_, xy_) = _stack_padded(y, 5, 1, zero=False)
        x_.copy_(x)
        torch.mul(x, x, out=xx_)
    else:  # one x for every y: its two statistics once
        x_padded, (x_, xx_) = _stack_padded(x, 2, 1, zero=False)
        x_.copy_(x)
        torch.mul(x, x, out=xx_)
        mu_x, xx = _box_filled(x_padded).split(c, 1)
        padded, (y_, yy_, xy_) = _stack_padded(y, 3, 1, zero=False)
    y_.copy_(y)
    torch.mul(y, y, out=yy_)
    torch.mul(x, y, out=xy_)
    if x.shape[0] == y.shape[0]:
        mu_x, mu_y, xx, yy, xy = _box_filled(padded).split(c, 1)
    else:
        mu_y, yy, xy = _box_filled(padded).split(c, 1)
    mu_xy = mu_x * mu_y
    a1 = (2 * mu_xy).add_(SSIM_C1)
    a2 = xy.sub_(mu_xy).mul_(2).add_(SSIM_C2)
    mu_xx, mu_yy = mu_x * mu_x, mu_y * mu_y
    d1 = (mu_xx + mu_yy).add_(SSIM_C1)
    d2 = yy.sub_(mu_yy).add_(xx.sub_(mu_xx)).add_(SSIM_C2)  # y's side first: x may be broadcast
    denominator = d1 * d2
    index = (a1 * a2).div_(denominator)  # a quotient, not a product with 1 / D: SSIM(x, x) is exactly 1
    return index, (x, y, mu_x, mu_y, a1, a2, d1, d2, denominator, index)


def _ssim_backward(
    saved: tuple[torch.Tensor, ...], grad: torch.Tensor, need_x: bool, need_y: bool
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The gradients of sum(grad * SSIM) w.r.t. x and y, by the chain rule through the five
    box-filtered statistics (mu_x, mu_y, E[x^2], E[y^2], E[xy]); ``grad`` is consumed."""
    x, y, mu_x, mu_y, a1, a2, d1, d2, denominator, index = saved
    scaled = grad / denominator
    d_a2 = scaled * a1
    d_a = scaled.mul_(a2).sub_(d_a2)  # dL/dA1 - dL/dA2
    weighted = grad.mul_(index)
    d_d2 = weighted / d2
    d_d = weighted.div_(d1).sub_(d_d2).neg_()  # dL/dD1 - dL/dD2, with dL/dD = -grad SSIM / D
    d_d2.neg_()
    # twice the gradients w.r.t. the statistics: mu_x and/or mu_y, E[x^2] = E[y^2] (both dL/dD2), E[xy]
    groups = int(need_x) + int(need_y) + 2
    padded, inside = _stack_padded(d_a, groups, 2, zero=True)
    if need_x:
        torch.mul(mu_y, d_a, out=inside[0]).add_(mu_x * d_d).mul_(2)
    if need_y:
        torch.mul(mu_x, d_a, out=inside[int(need_x)]).add_(mu_y * d_d).mul_(2)
    torch.mul(d_d2, 2, out=inside[-2])
    torch.mul(d_a2, 2, out=inside[-1])
    back = _box_adjoint(padded).split(x.shape[1], 1)
    square, cross = back[-2], back[-1]
    grad_x = (x * square).add_(y * cross).add_(back[0]) if need_x else None
    grad_y = (y * square).add_(x * cross).add_(back[int(need_x)]) if need_y else None
    return _unbroadcast(grad_x, x), grad_y


def _unbroadcast(grad: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor | None:
    """``grad`` summed over the batch where ``like`` (batch 1) was broadcast."""
    if grad is not None and grad.shape[0] != like.shape[0]:
        return grad.sum(0, keepdim=True)
    return grad


class _SSIM(torch.autograd.Function):
    """:func:`ssim` with its gradient written out (gradcheck-tested against autograd)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # noqa: ANN001
        index, saved = _ssim_forward(x, y)
        ctx.save_for_backward(*saved)
        return index

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:  # noqa: ANN001
        return _ssim_backward(ctx.saved_tensors, grad.clone(), *ctx.needs_input_grad[:2])


class _PhotometricError(torch.autograd.Function):
    """:func:`photometric_error` in one node: the same forward arithmetic, and the gradient of rho
    through the clamp, the channel means and the pixel term by hand (gradcheck-tested), so that the
    backward pass makes a few passes over the images instead of one per elementary operation."""

    @staticmethod
    def forward(ctx, pred: torch.Tensor, target: torch.Tensor, alpha: float, norm: str) -> torch.Tensor:  # noqa: ANN001
        index, saved = _ssim_forward(target, pred)  # target first: it may be shared
        signed = pred - target
        diff = signed.abs()
        pixel = diff if norm == "l1" else diff * diff
        half = index.neg().add_(1.0).mul_(0.5)
        in_range = (half >= 0.0) & (half <= 1.0)  # where the clamp passes the gradient
        ssim_term = half.clamp_(0.0, 1.0)
        ctx.save_for_backward(signed, in_range, *saved)
        ctx.alpha, ctx.norm = alpha, norm
        return alpha * ssim_term.mean(1, keepdim=True) + (1.0 - alpha) * pixel.mean(1, keepdim=True)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # noqa: ANN001
        signed, in_range, *saved = ctx.saved_tensors
        need_pred, need_target = ctx.needs_input_grad[:2]
        channels = signed.shape[1]
        grad_index = (grad * (-0.5 * ctx.alpha / channels)).mul(in_range)
        grad_target, grad_pred = _ssim_backward(tuple(saved), grad_index, need_target, need_pred)
        pixel_slope = signed.sign() if ctx.norm == "l1" else 2.0 * signed
        grad_pixel = pixel_slope.mul_(grad * ((1.0 - ctx.alpha) / channels))
        if grad_pred is not None:
            grad_pred = grad_pred.add_(grad_pixel)
        if grad_target is not None:
            grad_target = grad_target - _unbroadcast(grad_pixel, grad_target)
        return grad_pred, grad_target, None, None


def photometric_error(
    pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85, norm: Literal["l1", "l2"] = "l2"
) -> torch.Tensor:
    """Per-pixel photometric error rho = alpha clamp((1 - SSIM)/2, 0, 1) + (1 - alpha) |pred - target|^p.

    Both terms are averaged over channels; p = 2 for ``"l2"`` (the paper's "L2 and SSIM", the
    default, as :attr:`ltmvo.config.LossConfig.norm`'s), 1 for ``"l1"`` (Monodepth2).

    Args:
        pred: ``[B, C, H, W]`` synthesised image in [0, 1].
        target: ``[B, C, H, W]`` target image in [0, 1], or ``[1, C, H, W]``: one target for all.
        alpha: weight of the SSIM term, in [0, 1].
        norm: ``"l1"`` or ``"l2"``, the pixel term's exponent.

    Returns:
        ``[B, 1, H, W]`` non-negative error; 0 where the images agree.

    Example:
        >>> x = torch.rand(2, 3, 8, 8)
        >>> photometric_error(x, x).abs().max().item()
        0.0
    """
    _check_same(pred, target, "pred", "target", broadcast=True)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha: expected a weight in [0, 1], got {alpha!r}")
    if norm not in ("l1", "l2"):
        raise ValueError(f"norm: expected 'l1' or 'l2', got {norm!r}")
    return _PhotometricError.apply(pred, target, float(alpha), norm)


def identity_errors(
    target: torch.Tensor,
    identity: Sequence[torch.Tensor],
    alpha: float = 0.85,
    norm: Literal["l1", "l2"] = "l2",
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
        # a few images per call: on a CPU the statistics of a whole batch fall out of the cache
        errors = torch.cat(
            [
                torch.cat(
                    [
                        photometric_error(p, t, alpha, norm)
                        for p, t in zip(s.split(PHOTOMETRIC_CHUNK), target.split(PHOTOMETRIC_CHUNK))
                    ]
                )
                for s in identity
            ],
            dim=1,
        )
        noise = torch.randn(errors.shape, generator=generator, device=errors.device, dtype=errors.dtype)
        return errors - IDENTITY_NOISE * noise.abs()


def min_reprojection(
    target: torch.Tensor,
    warped: Sequence[torch.Tensor],
    identity: Sequence[torch.Tensor] | torch.Tensor | None = None,
    alpha: float = 0.85,
    norm: Literal["l1", "l2"] = "l2",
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
