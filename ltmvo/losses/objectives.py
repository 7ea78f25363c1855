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
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ltmvo.config import LossConfig
from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry import se3
from ltmvo.geometry.camera import reproject, sample
from ltmvo.losses.cycle import cycle_consistency
from ltmvo.losses.photometric import PHOTOMETRIC_CHUNK, identity_errors, min_reprojection, photometric_error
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
    pixels, _ = reproject(depth, T_target_to_source, K)
    return sample(source, pixels)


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


@dataclass(frozen=True)
class _TargetJobs:
    """J warps into each of G targets (all scales, all sources of a target), full resolution.

    Attributes:
        target: ``[G, 3, H, W]``.
        source: ``[G, J, 3, H, W]``.
        disp: ``[G, J, 1, H, W]`` the target's disparity at the job's scale, upsampled.
        pose: ``[G, J, 4, 4]`` T_{target->source}.
        K: ``[G, 3, 3]``.
    """

    target: torch.Tensor
    source: torch.Tensor
    disp: torch.Tensor
    pose: torch.Tensor
    K: torch.Tensor


def _full_resolution(disp: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[B, T, 1, h, w]`` -> ``[B, T, 1, H, W]``, bilinear (Monodepth2's multi-scale warping)."""
    if disp.shape[-2:] == tuple(size):
        return disp
    return F.interpolate(disp.flatten(0, 1), size=size, mode="bilinear", align_corners=False).unflatten(
        0, disp.shape[:2]
    )


def _job_errors(jobs: _TargetJobs, weights: LossConfig) -> torch.Tensor:
    """rho(I_{s->t}, I_t) of every job, ``[G, J, 1, H, W]``.

    A call warps up to :data:`PHOTOMETRIC_CHUNK` sources into one target, whose SSIM statistics are then
    computed once for all of them.
    """
    errors = []
    for g in range(jobs.target.shape[0]):
        for part in range(0, jobs.source.shape[1], PHOTOMETRIC_CHUNK):
            jobs_part = slice(part, part + PHOTOMETRIC_CHUNK)
            warped = synthesise(
                jobs.source[g, jobs_part], jobs.disp[g, jobs_part], jobs.pose[g, jobs_part], jobs.K[g : g + 1], weights
            )
            errors.append(photometric_error(warped, jobs.target[g : g + 1], weights.alpha, weights.norm))
    return torch.cat(errors).view(*jobs.source.shape[:2], *errors[0].shape[1:])


def _minimum(errors: torch.Tensor, identity: torch.Tensor | None) -> torch.Tensor:
    """The per-pixel minimum over sources (with auto-masking: over the identity errors too, which
    come first, so that a tie goes to the identity), as :func:`min_reprojection`.

    Args:
        errors: ``[S, B', k, H, W]``: k warped sources per target, at every scale.
        identity: ``[B', k', H, W]`` :func:`identity_errors` of the targets, or None.

    Returns:
        ``[S, B', H, W]``.
    """
    if identity is not None:
        errors = torch.cat([identity.expand(errors.shape[0], *identity.shape), errors], dim=2)
    return errors.min(dim=2).values


def _scale_mean(loss_maps: torch.Tensor) -> torch.Tensor:
    """The mean over pixels at each scale, then over the scales: ``[S, ...] -> []``."""
    return loss_maps.flatten(1).mean(dim=1).mean()


def _flat(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(-1, *x.shape[2:])


def full_objective(
    frames: torch.Tensor,
    disps: Sequence[torch.Tensor],
    poses: dict[str, torch.Tensor],
    K: torch.Tensor,
    weights: LossConfig,
    *,
    anchor_depth_gradient: bool = True,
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
        anchor_depth_gradient: whether L_{A,abs}'s gradient reaches frame 0's disparity (the paper's
            end-to-end training); False holds it constant, so that L_{A,abs} trains the poses only
            (:attr:`ltmvo.config.ModelConfig.second_layer_input_gradient`).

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
    targets = frames[:, 1 : n - 1]
    T_to_previous = se3.inverse(_flat(rel[:, : n - 2])).view(batch, inner, 4, 4)  # T_{t->t-1}
    T_to_following = rel[:, 1:]  # T_{t->t+1}
    with_abs_appearance = use_abs and weights.use_abs_appearance

    identity_inner = identity_abs = None
    if weights.automask:
        identity_inner = identity_errors(
            _flat(targets), [_flat(frames[:, : n - 2]), _flat(frames[:, 2:])], weights.alpha, weights.norm
        )
        if with_abs_appearance:
            anchor = frames[:, :1].expand(batch, n - 1, *frames.shape[2:])
            identity_abs = identity_errors(_flat(anchor), [_flat(frames[:, 1:])], weights.alpha, weights.norm)

    # Every scale's disparity at full resolution (Monodepth2), so that a target's warps from all its
    # sources at all scales share one image size and one set of target statistics.
    count = len(disps)
    size = frames.shape[-2:]
    full = torch.stack([_full_resolution(d[:, : n - 1], size) for d in disps], dim=2)  # [B, N-1, S, 1, H, W]

    # L_A: target t from sources t-1 and t+1; jobs ordered (scale, source)
    sources = torch.stack([frames[:, : n - 2], frames[:, 2:]], dim=2)  # [B, N-2, 2, 3, H, W]
    inner_pose = torch.stack([T_to_previous, T_to_following], dim=2)  # [B, N-2, 2, 4, 4]
    inner_jobs = _TargetJobs(
        _flat(targets),
        sources[:, :, None].expand(-1, -1, count, -1, -1, -1, -1).reshape(batch * inner, 2 * count, *sources.shape[3:]),
        full[:, 1 : n - 1, :, None].expand(-1, -1, -1, 2, -1, -1, -1).reshape(batch * inner, 2 * count, 1, *size),
        inner_pose[:, :, None].expand(-1, -1, count, -1, -1, -1).reshape(batch * inner, 2 * count, 4, 4),
        K[:, None].expand(batch, inner, 3, 3).reshape(-1, 3, 3),
    )
    inner_errors = _job_errors(inner_jobs, weights).view(batch * inner, count, 2, *size).transpose(0, 1)
    out = {"appearance": _scale_mean(_minimum(inner_errors, identity_inner))}
    smoothness = []
    for scale, disp in enumerate(disps):
        smooth_disp = _flat(disp[:, : n - 1])
        guide = _flat(frames[:, : n - 1])
        if guide.shape[-2:] != smooth_disp.shape[-2:]:
            guide = F.interpolate(guide, size=smooth_disp.shape[-2:], mode="area")
        smoothness.append(edge_aware_smoothness(smooth_disp, guide) / 2**scale)
    out["smoothness"] = torch.stack(smoothness).mean()
    if with_abs_appearance:
        # L_{A,abs}: target 0 from every later frame t; jobs ordered (scale, t)
        later = frames[:, 1:]
        anchor_disp = full[:, :1] if anchor_depth_gradient else full[:, :1].detach()
        anchor_jobs = _TargetJobs(
            frames[:, 0],
            later[:, None].expand(-1, count, -1, -1, -1, -1).reshape(batch, count * (n - 1), *later.shape[2:]),
            anchor_disp.transpose(1, 2).expand(-1, -1, n - 1, -1, -1, -1).reshape(batch, count * (n - 1), 1, *size),
            poses["abs"][:, None].expand(-1, count, -1, -1, -1).reshape(batch, count * (n - 1), 4, 4),
            K,
        )
        anchor_errors = _job_errors(anchor_jobs, weights).view(batch, count, n - 1, *size).transpose(0, 1)
        out["appearance_abs"] = _scale_mean(_minimum(anchor_errors.reshape(count, -1, 1, *size), identity_abs))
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
    disp = (
        anchor_disps[:, :, None].expand(batch, m, steps, *anchor_disps.shape[2:]).reshape(-1, *anchor_disps.shape[2:])
    )
    K_all = K[:, None].expand(batch, m * steps, 3, 3).reshape(-1, 3, 3)
    return long_term_frame_loss(anchor, sources, disp, T_anchor_to_frame.reshape(-1, 4, 4), K_all, weights)
