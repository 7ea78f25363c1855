"""The paper's training objectives: L_full (stage 1, eq. 8) and L_long (stage 2, eq. 10).

Assembled from the component losses; each term is returned on its own so that it can be logged.
Pose convention: T_{a->b} maps camera-a points to camera b. Synthesising target t from source s
samples I_s at proj(K T_{t->s} D_t K^-1 p_t), so the relative poses of the pose net are used as
follows (N frames, t = 1..N-2 for L_A):

- source t+1: T_{t->t+1} = ``rel[:, t]``;
- source t-1: T_{t->t-1} = ``rel[:, t-1]``^-1;
- L_{A,abs}, source t into target 0: T_{0->t} = ``abs[:, t-1]``.

Multi-scale as Monodepth2: every scale's disparity is upsampled to full resolution before warping,
so the appearance terms compare full-resolution images; smoothness is computed at each scale's own
resolution and weighted by 1 / 2^s; all terms are averaged over the scales
(:attr:`~ltmvo.config.LossConfig.scales` of them, the finest first).

Every function takes its settings as a :class:`~ltmvo.config.LossConfig`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from ltmvo.config import LossConfig
from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry import se3
from ltmvo.geometry.camera import inverse_warp
from ltmvo.losses.cycle import cycle_consistency
from ltmvo.losses.photometric import identity_errors, min_reprojection
from ltmvo.losses.smoothness import edge_aware_smoothness
from ltmvo.nn.depth_net import disp_to_depth

__all__ = ["full_objective", "long_term_frame_loss", "long_term_objective", "synthesise"]


def synthesise(
    source: torch.Tensor, disp: torch.Tensor, T_target_to_source: torch.Tensor, K: torch.Tensor, weights: LossConfig
) -> torch.Tensor:
    """Warp ``source`` into the target view using the target's disparity at any scale.

    Args:
        source: ``[B, 3, H, W]`` full-resolution source image.
        disp: ``[B, 1, h, w]`` sigmoid disparity of the target (upsampled bilinearly to H x W).
        T_target_to_source: ``[B, 4, 4]`` T_{t->s}.
        K: ``[B, 3, 3]`` intrinsics of the full-resolution images.
        weights: the depth range.

    Returns:
        ``[B, 3, H, W]`` the synthesised target I_{s->t}.
    """
    height, width = source.shape[-2:]
    if disp.shape[-2:] != (height, width):
        disp = F.interpolate(disp, size=(height, width), mode="bilinear", align_corners=False)
    _, depth = disp_to_depth(disp, weights.min_depth, weights.max_depth)
    warped, _ = inverse_warp(source, depth, T_target_to_source, K)
    return warped


def _appearance(
    target: torch.Tensor,
    sources: Sequence[torch.Tensor],
    poses: Sequence[torch.Tensor],
    disp: torch.Tensor,
    K: torch.Tensor,
    weights: LossConfig,
    identity: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean of the per-pixel minimum reprojection error over ``sources`` (flattened batches).

    ``identity``: the sources' precomputed :func:`identity_errors` (scale-independent), or None to
    compute them here; ignored without auto-masking.
    """
    warped = [synthesise(s, disp, T, K, weights) for s, T in zip(sources, poses)]
    if not weights.automask:
        identity = None
    elif identity is None:
        identity = identity_errors(target, sources, weights.alpha, weights.norm)
    loss_map, _ = min_reprojection(target, warped, identity, weights.alpha, weights.norm)
    return loss_map.mean()


def _flat(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(-1, *x.shape[2:])


def full_objective(
    frames: torch.Tensor,
    disps: Sequence[torch.Tensor],
    poses: dict[str, torch.Tensor],
    K: torch.Tensor,
    weights: LossConfig,
) -> dict[str, torch.Tensor]:
    """L_full = L_A + lambda_1 L_S + L_{A,abs} + lambda_2 L_P on a snippet (paper eq. 8).

    Args:
        frames: ``[B, N, 3, H, W]`` the unaugmented snippet in [0, 1], N >= 3.
        disps: per scale s, ``[B, N_d, 1, H/2^s, W/2^s]`` sigmoid disparities of frames
            0..N_d-1 (N_d >= N-1: the last frame's disparity is not used); only the first
            ``weights.scales`` scales are used.
        poses: the pose net's outputs: ``"rel"`` ``[B, N-1, 4, 4]`` (T_{t-1->t}) and, for two-layer
            variants, ``"abs"`` ``[B, N-1, 4, 4]`` (T_{0->t}).
        K: ``[B, 3, 3]`` intrinsics of the frames.
        weights: loss settings; L_{A,abs} and L_P are included when enabled and ``"abs"`` exists.

    Returns:
        dict of scalars: ``"appearance"`` (L_A), ``"smoothness"`` (L_S), ``"appearance_abs"``
        (L_{A,abs}) and ``"cycle"`` (L_P) when used, and ``"total"``.
    """
    check_shape(frames, ["B", "N", 3, "H", "W"], "frames")
    batch, n = frames.shape[:2]
    if n < 3:
        raise ShapeError(f"frames: L_A needs at least 3 frames per snippet, got N = {n}")
    check_shape(poses["rel"], [batch, n - 1, 4, 4], "poses['rel']")
    check_shape(K, [batch, 3, 3], "K")
    if not disps:
        raise ShapeError("disps: expected at least one scale")
    for s, d in enumerate(disps):
        check_shape(d, [batch, "N", 1, "h", "w"], f"disps[{s}]")
        if d.shape[1] < n - 1:
            raise ShapeError(f"disps[{s}]: expected disparities of at least {n - 1} frames, got {d.shape[1]}")
    disps = list(disps)[: weights.scales]
    use_abs = "abs" in poses and poses["abs"] is not None
    if use_abs:
        check_shape(poses["abs"], [batch, n - 1, 4, 4], "poses['abs']")

    rel = poses["rel"]
    inner = n - 2  # targets t = 1..N-2
    K_inner = K[:, None].expand(batch, inner, 3, 3).reshape(-1, 3, 3)
    targets = _flat(frames[:, 1 : n - 1])
    previous, following = _flat(frames[:, : n - 2]), _flat(frames[:, 2:])
    T_to_previous = se3.inverse(_flat(rel[:, : n - 2]))  # T_{t->t-1}
    T_to_following = _flat(rel[:, 1:])  # T_{t->t+1}

    identity_inner = identity_abs = None
    if weights.automask:
        identity_inner = identity_errors(targets, [previous, following], weights.alpha, weights.norm)
    terms: dict[str, list[torch.Tensor]] = {"appearance": [], "smoothness": []}
    if use_abs and weights.use_abs_appearance:
        terms["appearance_abs"] = []
        K_abs = K[:, None].expand(batch, n - 1, 3, 3).reshape(-1, 3, 3)
        anchor = frames[:, :1].expand(batch, n - 1, *frames.shape[2:]).reshape(-1, *frames.shape[2:])
        abs_sources = _flat(frames[:, 1:])
        T_abs = _flat(poses["abs"])
        if weights.automask:
            identity_abs = identity_errors(anchor, [abs_sources], weights.alpha, weights.norm)
    for scale, disp in enumerate(disps):
        disp_inner = _flat(disp[:, 1 : n - 1])
        terms["appearance"].append(
            _appearance(
                targets, [previous, following], [T_to_previous, T_to_following], disp_inner, K_inner, weights,
                identity_inner,
            )
        )
        smooth_disp = _flat(disp[:, : n - 1])
        guide = _flat(frames[:, : n - 1])
        if guide.shape[-2:] != smooth_disp.shape[-2:]:
            guide = F.interpolate(guide, size=smooth_disp.shape[-2:], mode="area")
        terms["smoothness"].append(edge_aware_smoothness(smooth_disp, guide) / 2**scale)
        if "appearance_abs" in terms:
            disp_anchor = disp[:, :1].expand(batch, n - 1, *disp.shape[2:]).reshape(-1, *disp.shape[2:])
            terms["appearance_abs"].append(
                _appearance(anchor, [abs_sources], [T_abs], disp_anchor, K_abs, weights, identity_abs)
            )

    out = {name: torch.stack(values).mean() for name, values in terms.items()}
    if use_abs and weights.use_cycle:
        out["cycle"] = cycle_consistency(poses["abs"], rel)
    total = out["appearance"] + weights.smoothness_weight * out["smoothness"]
    if "appearance_abs" in out:
        total = total + out["appearance_abs"]
    if "cycle" in out:
        total = total + weights.cycle_weight * out["cycle"]
    out["total"] = total
    return out


def long_term_frame_loss(
    anchor: torch.Tensor,
    source: torch.Tensor,
    anchor_disp: torch.Tensor,
    T_anchor_to_source: torch.Tensor,
    K: torch.Tensor,
    weights: LossConfig,
) -> torch.Tensor:
    """One term of L_long: rho(I_a, I_{t->a}) for anchor a = m(N-1) and a frame t of its snippet.

    Args:
        anchor: ``[B, 3, H, W]`` the snippet's first frame I_{m(N-1)}.
        source: ``[B, 3, H, W]`` frame I_t of the snippet.
        anchor_disp: ``[B, 1, h, w]`` the anchor's (cached, frozen) disparity.
        T_anchor_to_source: ``[B, 4, 4]`` the second layer's T_{a->t}.
        K: ``[B, 3, 3]`` intrinsics.
        weights: loss settings (rho, auto-mask, depth range).

    Returns:
        scalar, the mean per-pixel (auto-masked) error.
    """
    return _appearance(anchor, [source], [T_anchor_to_source], anchor_disp, K, weights)


def long_term_objective(
    frames: torch.Tensor,
    anchor_disps: torch.Tensor,
    T_anchor_to_frame: torch.Tensor,
    K: torch.Tensor,
    weights: LossConfig,
) -> torch.Tensor:
    """L_long (paper eq. 10) over M snippets of N frames sharing end frames.

    Args:
        frames: ``[B, M(N-1)+1, 3, H, W]`` the long sequence.
        anchor_disps: ``[B, M, 1, h, w]`` disparities of the anchors m(N-1).
        T_anchor_to_frame: ``[B, M, N-1, 4, 4]``: entry ``[:, m, j]`` is T_{m(N-1) -> m(N-1)+j+1}.
        K: ``[B, 3, 3]`` intrinsics.
        weights: loss settings.

    Returns:
        scalar: (1/M) sum_m (1/(N-1)) sum_t rho(I_{m(N-1)}, I_{t->m(N-1)}).
    """
    check_shape(T_anchor_to_frame, ["B", "M", "S", 4, 4], "T_anchor_to_frame")
    batch, m, steps = T_anchor_to_frame.shape[:3]
    check_shape(frames, [batch, m * steps + 1, 3, "H", "W"], "frames")
    check_shape(anchor_disps, [batch, m, 1, "h", "w"], "anchor_disps")
    anchors = frames[:, : m * steps : steps]  # [B, M, 3, H, W]
    image_shape = frames.shape[2:]
    anchor = anchors[:, :, None].expand(batch, m, steps, *image_shape).reshape(-1, *image_shape)
    sources = frames[:, 1:].reshape(batch, m, steps, *image_shape).reshape(-1, *image_shape)
    disp = anchor_disps[:, :, None].expand(batch, m, steps, *anchor_disps.shape[2:]).reshape(-1, *anchor_disps.shape[2:])
    K_all = K[:, None].expand(batch, m * steps, 3, 3).reshape(-1, 3, 3)
    return long_term_frame_loss(anchor, sources, disp, T_anchor_to_frame.reshape(-1, 4, 4), K_all, weights)
