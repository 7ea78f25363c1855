"""Photometric pose refinement: each learned pose polished by direct image alignment, depth fixed.

A pose net answers in one forward pass and carries the biases of the data it was trained on; on a
camera it has not seen its translations can follow the image motion rather than the geometry (a
turn read as forward motion). Direct methods (DSO: Engel et al., TPAMI 2018; D3VO: Yang et al.,
CVPR 2020, which aligns with learned depth) instead take the pose that best explains the new image
from the previous one. This module does the latter per frame pair, with the model's own depth and
the training losses' photometric error, from the learned pose:

    T^_{t->t-1} = argmin_T  mean_p min( rho(I_{t-1}<T, D_t, K>(p), I_t(p)), rho(I_{t-1}(p), I_t(p)) )

where I_{t-1}<T, D_t, K> is I_{t-1} warped into view t (:func:`~ltmvo.geometry.camera.inverse_warp`
with the depth D_t of the new frame), rho is :func:`~ltmvo.losses.photometric.photometric_error`
(SSIM + L1/L2) and the second term is Monodepth2's auto-mask: a pixel that the unwarped frame
explains as well (a static scene part, a textureless patch) takes that constant error and gives no
gradient. A pixel warped out of the image takes the largest error, 1, so that the optimum cannot
push the scene out of view. The six parameters are se(3) coordinates of T_{t->t-1}
(:func:`~ltmvo.geometry.se3.exp`), minimised by L-BFGS with a strong-Wolfe line search from the
learned pose. Only the past is used (frames t-1 and t), so the stream stays causal and each frame
costs the same.

The translation comes out in the depth's unit, so the depth net fixes its scale frame by frame
(and ``--camera-height`` makes it metric as for the learned pose). K enters the warp: a wrong K
gives another pose.

Convention: T_{t-1->t} maps points of camera t-1 to camera t, as everywhere in the project; the
optimisation runs on its inverse T_{t->t-1}, which the inverse warp of view t takes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from ltmvo.agent import Observation, OnLearnedPose, StreamingVO
from ltmvo.errors import ShapeError, check_shape
from ltmvo.geometry import se3, se3_numpy
from ltmvo.geometry.camera import inverse_warp, scale_intrinsics
from ltmvo.losses.photometric import photometric_error
from ltmvo.nn.depth_net import disp_to_depth

__all__ = ["RefinedVO", "RefinementConfig", "alignment_error", "refine_pose"]

# The error of a pixel warped out of the image: rho's largest value (SSIM term and pixel term <= 1).
_OUTSIDE_ERROR = 1.0


@dataclass(frozen=True)
class RefinementConfig:
    """Settings of :func:`refine_pose`.

    Attributes:
        iterations: L-BFGS iterations at most per pyramid level (it stops earlier once the error
            no longer changes).
        levels: pyramid levels, coarse to fine: level k halves the images k times (2x2 area
            averages, K scaled to match); 1 aligns at the given size alone.
        alpha: SSIM weight of the photometric error (the training loss's ``loss.alpha``).
        norm: its pixel term, ``"l1"`` or ``"l2"`` (the training loss's ``loss.norm``).
    """

    iterations: int = 40
    levels: int = 1
    alpha: float = 0.85
    norm: Literal["l1", "l2"] = "l2"

    def __post_init__(self) -> None:
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) or self.iterations < 1:
            raise ValueError(f"iterations: expected a positive integer, got {self.iterations!r}")
        if isinstance(self.levels, bool) or not isinstance(self.levels, int) or self.levels < 1:
            raise ValueError(f"levels: expected a positive integer, got {self.levels!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha: expected a weight in [0, 1], got {self.alpha!r}")
        if self.norm not in ("l1", "l2"):
            raise ValueError(f"norm: expected 'l1' or 'l2', got {self.norm!r}")


def alignment_error(
    T_target_to_source: torch.Tensor,
    target: torch.Tensor,
    source: torch.Tensor,
    depth_target: torch.Tensor,
    K: torch.Tensor,
    identity_error: torch.Tensor | None = None,
    config: RefinementConfig = RefinementConfig(),
) -> torch.Tensor:
    """The mean auto-masked photometric error of ``source`` warped into the target view by a pose.

    Args:
        T_target_to_source: ``[B, 4, 4]`` T_{t->s}.
        target: ``[B, 3, H, W]`` I_t in [0, 1].
        source: ``[B, 3, H, W]`` I_s in [0, 1].
        depth_target: ``[B, 1, H, W]`` D_t (positive).
        K: ``[B, 3, 3]`` intrinsics in pixels of these images.
        identity_error: ``[B, 1, H, W]`` rho(I_s, I_t), the auto-mask's competitor (computed when None).
        config: the photometric error's weights.

    Returns:
        A scalar: the mean over pixels and batch of min(error of the warp, identity error), where a
        pixel warped outside the image counts as the largest error.
    """
    warped, valid = inverse_warp(source, depth_target, T_target_to_source, K)
    error = photometric_error(warped, target, config.alpha, config.norm)
    error = torch.where(valid, error, torch.full_like(error, _OUTSIDE_ERROR))
    if identity_error is None:
        with torch.no_grad():
            identity_error = photometric_error(source, target, config.alpha, config.norm)
    return torch.minimum(error, identity_error).mean()


def refine_pose(
    T_init: torch.Tensor,
    previous: torch.Tensor,
    current: torch.Tensor,
    depth_current: torch.Tensor,
    K: torch.Tensor,
    config: RefinementConfig = RefinementConfig(),
) -> tuple[torch.Tensor, float, float]:
    """T_{t-1->t} that best aligns frame t-1 to frame t, with frame t's depth fixed.

    Args:
        T_init: ``[4, 4]`` the starting T_{t-1->t} (the learned pose).
        previous: ``[3, H, W]`` I_{t-1} in [0, 1].
        current: ``[3, H, W]`` I_t in [0, 1].
        depth_current: ``[H, W]`` or ``[1, H, W]`` D_t, positive; the translation comes out in its unit.
        K: ``[3, 3]`` intrinsics in pixels of both frames.
        config: iterations and the photometric error's weights.

    Returns:
        ``(T, initial_error, final_error)``: the refined ``[4, 4]`` T_{t-1->t} (``T_init``'s dtype),
        and the :func:`alignment_error` at the start and the end. Should the optimisation not lower
        the error (a NaN, say), ``T_init`` comes back with equal errors.

    Example:
        >>> K = torch.tensor([[60.0, 0, 31.5], [0, 60.0, 15.5], [0, 0, 1]])
        >>> image = torch.rand(3, 32, 64)
        >>> T, before, after = refine_pose(torch.eye(4), image, image, torch.ones(32, 64), K)
        >>> bool(torch.allclose(T, torch.eye(4), atol=1e-4)), after <= before
        (True, True)
    """
    check_shape(T_init, [4, 4], "T_init")
    check_shape(previous, [3, "H", "W"], "previous")
    check_shape(current, [3, "H", "W"], "current")
    check_shape(K, [3, 3], "K")
    if previous.shape != current.shape:
        raise ShapeError(f"current: expected the shape of previous {list(previous.shape)}, got {list(current.shape)}")
    depth = depth_current.reshape(1, 1, *depth_current.shape[-2:])
    if depth.shape[-2:] != current.shape[-2:]:
        raise ShapeError(
            f"depth_current: expected the image size {list(current.shape[-2:])}, got {list(depth_current.shape)}"
        )
    dtype = current.dtype
    pyramid = _pyramid(current[None], previous[None].to(dtype), depth.to(dtype), K.to(dtype)[None], config)
    errors_of = [_error_function(level, config) for level in pyramid]
    start = se3.log(se3.inverse(T_init.to(dtype)[None]))[0]
    xi = start.clone()
    for error_of in errors_of:
        xi = _minimise(xi, error_of, config.iterations)
    error_of = errors_of[-1]  # the given size's
    with torch.no_grad():
        initial, final = float(error_of(start)), float(error_of(xi))
    if not final <= initial:  # a NaN or a worse end: keep the learned pose
        return T_init.clone(), initial, initial
    return se3.inverse(se3.exp(xi[None]))[0].to(T_init.dtype), initial, final


_Level = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]  # target, source, depth, K


def _pyramid(
    target: torch.Tensor, source: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, config: RefinementConfig
) -> list[_Level]:
    """The images, depth and K at each level, coarsest first (2x2 area averages; a level whose
    image would be under 8 pixels on a side is left out)."""
    levels = [(target, source, depth, K)]
    for _ in range(config.levels - 1):
        target, source, depth, K = levels[-1]
        if min(target.shape[-2:]) < 16:
            break
        # an odd last row or column is dropped, which moves no pixel centre: K halves exactly
        K = scale_intrinsics(K, 0.5, 0.5, align_corners=False)
        levels.append((_halved(target), _halved(source), _halved(depth), K))
    return levels[::-1]


def _halved(x: torch.Tensor) -> torch.Tensor:
    """``[B, C, H, W]`` -> ``[B, C, H // 2, W // 2]``, each pixel the mean of a 2x2 block."""
    height, width = x.shape[-2:]
    return F.avg_pool2d(x[..., : height - height % 2, : width - width % 2], 2)


def _error_function(level: _Level, config: RefinementConfig) -> Callable[[torch.Tensor], torch.Tensor]:
    """xi ``[6]`` (se(3) of T_{t->t-1}) -> :func:`alignment_error` at ``level``."""
    target, source, depth, K = level
    with torch.no_grad():
        identity = photometric_error(source, target, config.alpha, config.norm)
    return lambda xi: alignment_error(se3.exp(xi[None]), target, source, depth, K, identity, config)


def _minimise(start: torch.Tensor, error_of: Callable[[torch.Tensor], torch.Tensor], iterations: int) -> torch.Tensor:
    """L-BFGS with a strong-Wolfe line search on one level's error function, from ``start``."""
    xi = start.clone().requires_grad_(True)
    optimiser = torch.optim.LBFGS([xi], lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        optimiser.zero_grad()
        error = error_of(xi)
        error.backward()
        return error

    with torch.enable_grad():
        optimiser.step(closure)
    result = xi.detach()
    return result if torch.isfinite(result).all() else start


class RefinedVO(OnLearnedPose):
    """Frame-by-frame VO: the learned pose of :class:`~ltmvo.agent.StreamingVO`, then :func:`refine_pose`.

    Same interface as ``StreamingVO`` (``reset``, ``act``, ``model``, ``device``); the
    observations must carry the frame's ``"intrinsics"`` (as ``envs.VOSequenceEnv``'s do), in
    pixels of the observed image; where the model works at another size, K is scaled to it.

    Args:
        learned: the streaming model; its depth net gives D_t, its pose net the starting pose.
        depth_range: ``(min_depth, max_depth)`` of the model's disparities.
        config: the refinement's settings.

    Attributes:
        errors: per frame after the first, ``(initial, final)`` :func:`alignment_error`.
    """

    needs_intrinsics = "the refined pose"

    def __init__(
        self,
        learned: StreamingVO,
        depth_range: tuple[float, float],
        config: RefinementConfig = RefinementConfig(),
    ) -> None:
        super().__init__(learned)
        self.depth_range = depth_range
        self.config = config
        self.errors: list[tuple[float, float]] = []
        self._previous: torch.Tensor | None = None

    def reset(self, observation: Observation) -> None:
        """Start a new stream at ``observation`` (a dict with ``"image"`` and ``"intrinsics"``)."""
        self.learned.reset(observation)
        self.errors = []
        self._previous = self.learned._frame(observation, "observation")[0]

    def act(self, observation: Observation) -> np.ndarray:
        """Advance by one frame: float32 ``[6]`` (rx, ry, rz, tx, ty, tz) of the refined T^_{t-1->t}."""
        if self._previous is None:
            raise RuntimeError("act: the stream has not started; call reset(first observation) first")
        learned = self.learned.act(observation)
        frame = self.learned._frame(observation, "observation")[0]
        K = self._working_intrinsics(observation, frame.shape[-2:])
        with torch.inference_mode():
            disps, _ = self.model.depth(frame[None, None])
            _, depth = disp_to_depth(disps[0][0, 0, 0].float(), *self.depth_range)
        T_init = torch.from_numpy(se3_numpy.from_vec(learned.astype(np.float64))).to(frame.device)
        T, initial, final = refine_pose(T_init, self._previous, frame, depth.clone(), K, self.config)
        self.errors.append((initial, final))
        self._previous = frame
        return se3_numpy.to_vec(T.cpu().numpy()).astype(np.float32)

    def _working_intrinsics(self, observation: Observation, size: torch.Size) -> torch.Tensor:
        """The observation's K, in pixels of the model's working size ``size`` (``(H, W)``)."""
        K = torch.as_tensor(self._intrinsics(observation), device=self.device)
        image = observation["image"]
        height, width = image.shape[-2:] if isinstance(image, torch.Tensor) else np.asarray(image).shape[:2]
        if (height, width) != tuple(size):
            K = scale_intrinsics(K, size[1] / width, size[0] / height, align_corners=False)
        return K.float()
